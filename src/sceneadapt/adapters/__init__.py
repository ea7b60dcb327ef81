"""sceneadapt.adapters."""

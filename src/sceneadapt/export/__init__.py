"""sceneadapt.export."""

"""sceneadapt.text."""

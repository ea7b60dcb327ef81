"""sceneadapt.stages."""

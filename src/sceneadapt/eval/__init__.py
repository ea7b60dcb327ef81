"""sceneadapt.eval."""

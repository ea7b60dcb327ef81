"""sceneadapt.metrics."""

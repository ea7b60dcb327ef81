"""sceneadapt.datamodules."""

"""sceneadapt.datamodules.synthetic."""

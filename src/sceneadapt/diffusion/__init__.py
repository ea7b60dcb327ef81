"""sceneadapt.diffusion."""

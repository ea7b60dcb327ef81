"""sceneadapt.scene."""

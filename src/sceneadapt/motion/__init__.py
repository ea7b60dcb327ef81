"""sceneadapt.motion."""

"""sceneadapt.datamodules.synthetic: the embedded procedural world (text-motion corpus in the
HumanML3D layout, scene-motion corpus in the TRUMANS layout). Entry point: :func:`write_world`."""

from sceneadapt.datamodules.synthetic.world import SIZES, write_world

__all__ = ["SIZES", "write_world"]

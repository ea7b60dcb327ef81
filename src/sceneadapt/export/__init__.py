"""sceneadapt.export: motion to BVH, glTF binary (with the scene), MP4/GIF, and the browser viewer.

``to_bvh`` / ``to_glb`` / ``to_video`` take joints (T, 22, 3) (Y up, metres) or 263-d features
(T, 263); ``sceneadapt export`` and ``sceneadapt view`` are their command lines.
"""

from sceneadapt.export.bvh import to_bvh
from sceneadapt.export.glb import to_glb
from sceneadapt.export.motion_input import as_joints
from sceneadapt.export.scene_geometry import colliding_joints, footprint, surface_mesh
from sceneadapt.export.video import render_frames, to_video
from sceneadapt.export.viewer import ViewerSample, viewer_html, write_viewer

__all__ = [
    "ViewerSample", "as_joints", "colliding_joints", "footprint", "render_frames", "surface_mesh", "to_bvh",
    "to_glb", "to_video", "viewer_html", "write_viewer",
]

"""In-graph head camera: RGB, depth and geom-id images ray-cast from MJX state.

Pure JAX, so it runs inside ``jit`` and ``vmap`` next to the physics: a batch of thousands of
episodes renders in one call on the GPU, with no external renderer in the training graph.

    cfg = CameraConfig(width=96, height=96)
    cam = camera_id(mj_model, "head")               # names in configs, ids resolved here
    frames = jax.vmap(lambda d: render(m, d, cam, cfg))(batch_data)   # Frame of (B, H, W, ...)
    images = to_uint8(frames.rgb)                   # (B, H, W, 3) uint8

See ``raycast`` for which geom types render exactly and how meshes appear (their bounding box).
"""

from hexjax.sim.camera.config import CameraConfig, camera_id, camera_names
from hexjax.sim.camera.image import Frame, pixel_rays, render, to_uint8
from hexjax.sim.camera.raycast import cast_rays, geom_rgba, select_geoms

__all__ = [
    "CameraConfig",
    "Frame",
    "camera_id",
    "camera_names",
    "cast_rays",
    "geom_rgba",
    "pixel_rays",
    "render",
    "select_geoms",
    "to_uint8",
]

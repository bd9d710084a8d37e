"""Reduced-resolution options that keep the reconstruct tests within their time budget."""

import dataclasses

from reconstruct.pipeline import ReconstructConfig

_D = ReconstructConfig()
SMALL = dataclasses.replace(
    _D,
    images=dataclasses.replace(_D.images, max_size_px=800),
    sfm=dataclasses.replace(_D.sfm, max_num_features=4096),
    dense=dataclasses.replace(_D.dense, max_size_px=500),
    mesh=dataclasses.replace(_D.mesh, web_faces=60_000),
    texture=dataclasses.replace(_D.texture, max_atlas_px=2048),
)

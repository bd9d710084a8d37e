"""Photos → metric, textured 3D model: images, sfm, scale, dense, mesh, texture."""

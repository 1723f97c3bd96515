"""Writers of what people look at: images, meshes, plots and reports."""

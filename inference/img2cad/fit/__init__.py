"""Fitting programs to the photo: rasterizer, camera and attribute fit, contact repair."""

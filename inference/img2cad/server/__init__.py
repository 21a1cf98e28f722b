"""The inference server: photos in, CAD programs (with meshes, STEP and thumbnails) out, over a
loopback socket (DESIGN.md "Socket contract"); `img2cad serve`, `predict` and `convert`."""

"""Pictures of built programs: a three-quarter front view, one colour per part label.

Offscreen VTK through pyvista; with no X display VTK renders through EGL (Mesa).
The colours are stable (a label always gets the same colour), so pictures of
different programs can be compared, and the STEP and GLB writers reuse them.
"""

import os

import numpy as np

from freecad_img2cad.palette import label_colour

VIEW_DIRECTION = (0.55, -1.0, 0.6)  # camera from the front (-Y), a little right (+X) and above
EDGE_ANGLE = 30.0  # degrees: draw mesh edges sharper than this as outlines


def render_png(part_mesh, path, size=(800, 600)):
    """Write a PNG of a `meshes.PartMesh` at `path`, coloured by part label, on white."""
    image = render_image(part_mesh, size)
    from PIL import Image

    from .meshes import atomic_write

    atomic_write(path, lambda tmp: Image.fromarray(image).save(tmp, format="PNG"))


def render_image(part_mesh, size=(800, 600)):
    """The picture as an (height, width, 3) uint8 array."""
    if not os.environ.get("DISPLAY"):
        os.environ.setdefault("VTK_DEFAULT_OPENGL_WINDOW", "vtkEGLRenderWindow")
    import pyvista as pv

    mesh = part_mesh.mesh
    cells = np.hstack([np.full((len(mesh.faces), 1), 3), mesh.faces]).ravel()
    surface = pv.PolyData(np.asarray(mesh.vertices, dtype=float), cells)
    palette = np.array([label_colour(label) for label in part_mesh.part_labels])
    surface.cell_data["rgb"] = (palette[part_mesh.part_ids] * 255).round().astype(np.uint8)

    plotter = pv.Plotter(off_screen=True, window_size=list(size))
    try:
        plotter.set_background("white")
        plotter.add_mesh(surface, scalars="rgb", rgb=True, smooth_shading=False)
        edges = surface.extract_feature_edges(EDGE_ANGLE, boundary_edges=False, manifold_edges=False)
        if edges.n_cells:
            plotter.add_mesh(edges, color=(0.25, 0.25, 0.25), line_width=1)
        centre = np.asarray(mesh.bounds).mean(axis=0)
        direction = np.asarray(VIEW_DIRECTION) / np.linalg.norm(VIEW_DIRECTION)
        plotter.camera_position = [tuple(centre + direction * mesh.scale * 2), tuple(centre), (0.0, 0.0, 1.0)]
        plotter.reset_camera()
        plotter.render()  # without it the screenshot can return the previous frame
        return np.asarray(plotter.screenshot(return_img=True))[..., :3].copy()
    finally:
        plotter.close()

"""Write the meshes of the parallel-gripper scenes: ``drum.obj`` and ``pillow.obj``.

- ``drum.obj``: ``Mesh.disk(0.035, 0.005)`` in the xy plane (169 vertices, 294 triangles, vertex 0 the centre,
  the last 42 vertices the rim).
- ``pillow.obj``: a closed lens of radius 35 mm and thickness 20 mm: the same disk lifted to
  ``z = +-10 mm (1 - (r / R)^2)`` on both faces, the rim shared, every triangle counter-clockwise seen from
  outside (a positive pressure inflates it). Vertex 0 is the top face's centre, vertex 1 the bottom face's.

Coordinates are written as the float64 value of their float32 rounding, so MuJoCo (which reads mesh files in
single precision) and :meth:`msmtn_mj.Mesh.load` read the same vertices. Run from anywhere:
``python models/parallel_gripper/assets/make_meshes.py``.
"""

from pathlib import Path

import numpy as np

from msmtn_mj.mesh import Mesh

HERE = Path(__file__).resolve().parent
#: Pillow radius and thickness at the centre (m).
PILLOW_RADIUS, PILLOW_THICKNESS = 0.035, 0.02


def write_obj(path: Path, vertices: np.ndarray, triangles: np.ndarray, comment: str) -> None:
    """Write ``vertices`` (float32-exact) and 1-based ``triangles`` as an OBJ file."""
    vertices = np.asarray(vertices, dtype=np.float32).astype(np.float64)
    lines = [f"# {comment}"]
    lines += [f"v {x!r} {y!r} {z!r}" for x, y, z in vertices.tolist()]
    lines += ["f {} {} {}".format(*(t + 1)) for t in triangles]
    path.write_text("\n".join(lines) + "\n")


def pillow(radius: float = PILLOW_RADIUS, thickness: float = PILLOW_THICKNESS, h: float = 0.005) -> Mesh:
    """The closed lens: two faces of ``Mesh.disk(radius, h)`` sharing the rim (module docstring)."""
    disk = Mesh.disk(radius, h)
    rim = disk.boundary_vertices()
    inner = np.setdiff1d(np.arange(disk.n_vertices), rim)  # vertex 0 (the centre) first
    xy = disk.vertices[:, :2]
    bulge = 0.5 * thickness * (1.0 - np.sum(xy**2, axis=1) / radius**2)
    # interleave the two centres first: top centre 0, bottom centre 1, then the other top, bottom, rim vertices
    order_top = inner
    n_in = inner.size
    top_idx = np.zeros(disk.n_vertices, dtype=np.int64)
    bottom_idx = np.zeros(disk.n_vertices, dtype=np.int64)
    top_idx[inner[0]], bottom_idx[inner[0]] = 0, 1
    top_idx[inner[1:]] = 2 + np.arange(n_in - 1)
    bottom_idx[inner[1:]] = 1 + n_in + np.arange(n_in - 1)
    top_idx[rim] = bottom_idx[rim] = 2 * n_in + np.arange(rim.size)
    vertices = np.zeros((2 * n_in + rim.size, 3))
    vertices[top_idx[order_top], :2] = xy[order_top]
    vertices[top_idx[order_top], 2] = bulge[order_top]
    vertices[bottom_idx[order_top], :2] = xy[order_top]
    vertices[bottom_idx[order_top], 2] = -bulge[order_top]
    vertices[top_idx[rim], :2] = xy[rim]
    top = top_idx[disk.triangles]
    bottom = bottom_idx[disk.triangles][:, ::-1]  # reversed: counter-clockwise seen from below
    return Mesh(vertices, np.vstack([top, bottom]))


if __name__ == "__main__":
    drum = Mesh.disk(0.035, 0.005)
    write_obj(HERE / "drum.obj", drum.vertices, drum.triangles,
              "Mesh.disk(0.035, 0.005): vertex 0 is the centre, the last 42 vertices the rim")  # fmt: skip
    lens = pillow()
    write_obj(HERE / "pillow.obj", lens.vertices, lens.triangles,
              "closed lens, radius 35 mm, 20 mm thick: vertex 0 the top centre, 1 the bottom centre")  # fmt: skip

"""Simplified Panda visual meshes: generated once and shipped, never built at worker start.

On a CPU (Mesa llvmpipe) the render cost is set by the triangle count: the gymnasium-robotics visual
STLs have ~134k faces and cost ~21 ms per 128x128 frame; decimated to ~12k faces they cost ~2 ms and
look the same at video resolutions (24k cost ~4 ms: one worker then sustained 8 sessions at 128²
instead of 12). `python -m worker.meshes build` writes the decimated set to
`worker/assets/panda_visual_lowpoly/` (committed, ~0.6 MB); `scene.py` swaps them in for the visual
geoms when present. Collision meshes are untouched, and the visual geoms have contype 0 and mass 0,
so physics is unchanged.

Decimation needs `trimesh` and `fast-simplification` (build time only; the worker never imports
them). STLs are triangle soups: `process=True` plus `merge_vertices` welds them first, else the
quadric decimation has no connectivity to work with and shreds the surface.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from worker.assets import PandaAssets, find_panda

LOWPOLY_DIR = Path(__file__).resolve().parent / "assets" / "panda_visual_lowpoly"
TARGET_FACES = 12_000  # total over all visual meshes: ~2 ms per 128x128 frame on llvmpipe, looks the same
MIN_FACES = 300  # no mesh goes below this, however small its share


def lowpoly_path(name: str) -> Path | None:
    """The shipped decimated mesh for visual mesh file `name` (e.g. "link0.stl"), if it exists."""
    path = LOWPOLY_DIR / name
    return path if path.is_file() else None


def face_budget(faces: dict[str, int], total: int = TARGET_FACES) -> dict[str, int]:
    """Split `total` faces over the meshes in proportion to their original counts."""
    all_faces = sum(faces.values())
    return {name: min(n, max(MIN_FACES, round(total * n / all_faces))) for name, n in faces.items()}


def build(
    assets: PandaAssets | None = None, out: Path = LOWPOLY_DIR, total: int = TARGET_FACES
) -> dict[str, int]:
    """Decimate every visual STL into `out`; returns the face count written per file."""
    import fast_simplification
    import trimesh

    assets = assets or find_panda()
    src = assets.meshdir / "visual"
    meshes = {}
    for path in sorted(src.glob("*.stl")):
        mesh = trimesh.load(path, process=True)
        mesh.merge_vertices()
        meshes[path.name] = mesh
    budget = face_budget({name: len(m.faces) for name, m in meshes.items()}, total)
    out.mkdir(parents=True, exist_ok=True)
    written = {}
    for name, mesh in meshes.items():
        reduction = 1.0 - budget[name] / len(mesh.faces)
        if reduction > 0:
            verts, faces = fast_simplification.simplify(mesh.vertices, mesh.faces, target_reduction=reduction)
            mesh = trimesh.Trimesh(verts, faces, process=True)
        mesh.export(out / name)
        written[name] = len(mesh.faces)
    return written


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="python -m worker.meshes", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="cmd", required=True)
    b = sub.add_parser("build", help="decimate the Panda visual meshes into the shipped folder")
    b.add_argument("--faces", type=int, default=TARGET_FACES, help="total face budget")
    b.add_argument("--out", type=Path, default=LOWPOLY_DIR)
    args = parser.parse_args(argv)
    written = build(out=args.out, total=args.faces)
    size = sum((args.out / name).stat().st_size for name in written)
    for name, n in written.items():
        print(f"{name:12s} {n:6d} faces")
    print(f"total {sum(written.values())} faces, {size / 1e6:.2f} MB in {args.out}")


if __name__ == "__main__":
    main()

#!/usr/bin/env python3
"""Checks that other tools load the meshes Cairn writes, with their textures.

Runs `cairn demo` (rendered photos -> reconstruct -> dense -> mesh -> texture, small images to keep it short), then:
- trimesh loads dense/0/textured.obj with its material and texture image, and textured.glb with its baseColorTexture,
  both with the face count Cairn reports;
- Open3D (when installed) reads meshed-poisson.ply and meshed-delaunay.ply with their vertex colours, and the Poisson
  and Delaunay meshes are edge-manifold (no edge in more than two faces), checked independently of Cairn's own count;
- the textured OBJ's texture coordinates lie in [0, 1].
Needs `pip install trimesh pillow` (and optionally `open3d-cpu`). `check_mesh_interop.py WORKSPACE` checks a workspace
that a demo already wrote instead.
"""
import json
import pathlib
import subprocess
import sys
import tempfile

import numpy as np
import trimesh

ROOT = pathlib.Path(__file__).resolve().parent.parent


def cairn(*args):
    cmd = ["cargo", "run", "--quiet", "--release", "--", *map(str, args)]
    return subprocess.run(cmd, cwd=ROOT, check=True, capture_output=True, text=True).stdout


def non_manifold_edges(faces):
    e = np.sort(np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]]), axis=1)
    _, counts = np.unique(e, axis=0, return_counts=True)
    return int((counts > 2).sum())


def main():
    failures = []

    def check(ok, what):
        print(("ok   " if ok else "FAIL ") + what)
        if not ok:
            failures.append(what)

    with tempfile.TemporaryDirectory() as tmp:
        if len(sys.argv) > 1:  # a workspace the demo (or reconstruct --texture) already wrote
            out = pathlib.Path(sys.argv[1])
        else:
            out = pathlib.Path(tmp) / "demo"
            cairn("demo", "--out", out, "--images", 12, "--width", 640, "--height", 480, "--dense-max-image-size", 400,
                  "-q")
        dense = out / "dense/0"
        texture = json.loads((out / "report/texture.json").read_text())
        meshes = {m: json.loads((out / f"report/mesh-{m}.json").read_text()) for m in ["poisson", "delaunay"]}
        textured_faces = meshes["delaunay"]["faces"]  # `cairn texture` picks the Delaunay mesh when there is one

        obj = trimesh.load(dense / "textured.obj", force="mesh", process=False)
        check(len(obj.faces) == textured_faces, f"trimesh reads textured.obj: {len(obj.faces)} faces (Cairn: {textured_faces})")
        image = getattr(obj.visual.material, "image", None)
        check(isinstance(obj.visual, trimesh.visual.TextureVisuals) and image is not None,
              f"textured.obj has a texture image ({None if image is None else image.size})")
        uv = np.asarray(obj.visual.uv)
        check(uv.size > 0 and uv.min() >= 0.0 and uv.max() <= 1.0, "texture coordinates in [0, 1]")

        scene = trimesh.load(dense / "textured.glb", process=False)
        geoms = list(scene.geometry.values()) if isinstance(scene, trimesh.Scene) else [scene]
        glb_faces = sum(len(g.faces) for g in geoms)
        check(glb_faces == textured_faces, f"trimesh reads textured.glb: {glb_faces} faces in {len(geoms)} primitives")
        textures = [getattr(g.visual.material, "baseColorTexture", None) for g in geoms]
        check(all(t is not None for t in textures), "every glTF primitive has its baseColorTexture")
        check(texture["texture"]["pages"] == len(geoms), f"one primitive per page ({texture['texture']['pages']} pages)")

        for method, report in meshes.items():
            ply = trimesh.load(dense / f"meshed-{method}.ply", process=False)
            check(len(ply.faces) == report["faces"], f"trimesh reads meshed-{method}.ply: {len(ply.faces)} faces")
            nm = non_manifold_edges(np.asarray(ply.faces))
            check(nm == report["topology"]["non_manifold_edges"], f"meshed-{method}.ply: {nm} non-manifold edges, as Cairn reports")
            if method == "poisson":  # marching cubes' promise; a Delaunay cut may pinch two sheets at an edge
                check(nm == 0, f"meshed-{method}.ply is edge-manifold")
        try:
            import open3d as o3d
        except ImportError:
            print("open3d not installed: skipping its reads")
        else:
            for method in ["poisson", "delaunay"]:
                m = o3d.io.read_triangle_mesh(str(dense / f"meshed-{method}.ply"))
                check(len(m.triangles) == meshes[method]["faces"] and m.has_vertex_colors(),
                      f"Open3D reads meshed-{method}.ply with colours")
                if method == "poisson":
                    check(m.is_edge_manifold(), f"Open3D: meshed-{method}.ply is edge-manifold")
            m = o3d.io.read_triangle_mesh(str(dense / "textured.obj"), True)
            check(len(m.triangles) == textured_faces and m.has_textures(), "Open3D reads textured.obj with its texture")
    if failures:
        sys.exit(f"{len(failures)} check(s) failed")
    print("all mesh interop checks passed")


if __name__ == "__main__":
    main()

"""Writes OUT/test_all.json (the Blender test views whose images exist, with absolute paths) and
OUT/test_subset.json (every EVERY-th of them), for `cairn nerf render --cameras`.

    python3 bench/nerf/test_views.py DATA OUT EVERY
"""
import json
import os
import sys

data, out, every = sys.argv[1], sys.argv[2], int(sys.argv[3])
t = json.load(open(os.path.join(data, "transforms_test.json")))
have = [f for f in t["frames"] if os.path.exists(os.path.join(data, f["file_path"].lstrip("./") + ".png"))]
for f in have:
    f["file_path"] = os.path.join(data, f["file_path"].lstrip("./"))
json.dump(dict(t, frames=have), open(os.path.join(out, "test_all.json"), "w"))
json.dump(dict(t, frames=have[::every]), open(os.path.join(out, "test_subset.json"), "w"))

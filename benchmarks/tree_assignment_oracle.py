"""The best share of apples any boundaries across the row can give their own tree, on the twin's orchards.

Issue 14 asks that 98 % of the detected fruit go to the right tree. The twin hangs each apple in its own
tree's canopy, and neighbouring canopies overlap, so an apple between two trunks may belong to either. This
script finds, with the truth, the best vertical plane across the row between every pair of neighbouring
trees (the plane that puts the most apples of the two with their own trunk), and prints the share of all
apples that such oracle boundaries assign right, beside the plain midpoints between trunks. No method that
cuts the row into slices along its axis can do better than the oracle; only the scene is built (no scan),
so it takes seconds.

    python benchmarks/tree_assignment_oracle.py --orchard paper dense row --seeds 1 2 3

Measured (2026-12-16): paper 0.983 / 0.984 / 0.993, dense 0.963 / 0.967 / 0.980, row (30 trees)
0.963 / 0.958 / 0.959 for seeds 1, 2, 3.
"""

from __future__ import annotations

import argparse

import numpy as np


def oracle_share(x_m: np.ndarray, tree: np.ndarray, n_trees: int) -> float:
    """The share of apples right under the best plane between each pair of neighbouring trees (trees in
    order along x)."""
    bounds = []
    for k in range(n_trees - 1):
        m = (tree == k) | (tree == k + 1)
        xs, ts = x_m[m], tree[m]
        cands = np.sort(xs)
        # apples of tree k left of b plus apples of tree k + 1 at or right of b, for every candidate b
        left_k = np.searchsorted(np.sort(xs[ts == k]), cands, side="left")
        right_k1 = (ts == k + 1).sum() - np.searchsorted(np.sort(xs[ts == k + 1]), cands, side="left")
        bounds.append(float(cands[int(np.argmax(left_k + right_k1))]))
    got = np.searchsorted(np.array(bounds), x_m, side="right")
    return float((got == tree).mean())


def main(argv: list[str] | None = None) -> None:
    from mtls.sim.config import preset
    from mtls.sim.scene import build_scene

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--orchard", nargs="+", default=["paper", "dense", "row"])
    ap.add_argument("--seeds", nargs="+", type=int, default=[1, 2, 3])
    args = ap.parse_args(argv)
    for name in args.orchard:
        for seed in args.seeds:
            scene = build_scene(preset(name).scene, seed)
            x, tree = scene.apple_centre[:, 0], scene.apple_tree
            mid = np.searchsorted((scene.tree_x[1:] + scene.tree_x[:-1]) / 2, x)
            print(f"{name:6s} seed {seed}: {x.size:5d} apples, {scene.tree_x.size:2d} trees; oracle planes "
                  f"{oracle_share(x, tree, scene.tree_x.size):.4f}, midpoints {(mid == tree).mean():.4f}")


if __name__ == "__main__":
    main()

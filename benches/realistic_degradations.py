"""Which key of the realistic preset breaks which scheme: each key alone on the rendered rig.

For every key of ``REALISTIC`` alone (then all of them): microscope 1's end-face fit at the 5-DOF
goal over 8 noise realisations (scatter of the centre, mean reported std, which is what IBVC weights
its features by, mean bias bound, bias against the scene's ground truth); and whether the calibration
sphere is found by each microscope at three calibration poses, which PBVC's clear-plane calibration needs.
Prints a Markdown table (BENCHMARKS.md, "The servo on the realistic preset").

    python benches/realistic_degradations.py
"""

from __future__ import annotations

from dataclasses import replace
from typing import Any

import microvis_rs as mv
import numpy as np
from microvis_rs.experiments.paper_experiments import EXPERIMENTS
from microvis_rs.simulation.realistic import REALISTIC
from microvis_rs.simulation.scene import parse_scene_table

GOAL = np.array(EXPERIMENTS["ibvc-5dof"].goal, float)
SPHERE_POSES = ([0.0] * 6, [0.3, 0.0, 0.3, 0.0, 0.0, 0.0], [-0.3, 0.1, -0.3, 0.0, 0.0, 0.0])


def end_face(table: dict[str, Any]) -> str:
    scene = parse_scene_table(table)[0]
    truth = scene.ground_truth(GOAL)["ellipse1"]
    fits = []
    for seed in range(8):
        try:
            fits.append(mv.fit_ellipse(scene.render(1, GOAL, seed=seed)))
        except mv.FeatureNotFound:
            pass
    if len(fits) < 2:
        return f"{len(fits)}/8 fits | | | |"
    xy = np.array([[f.xc, f.yc] for f in fits])
    scatter, reported = xy.std(axis=0, ddof=1), np.array([f.std[:2] for f in fits]).mean(axis=0)
    bias = xy.mean(axis=0) - truth[:2]
    bound = np.array([f.bias_bound[:2] for f in fits]).mean(axis=0)
    ratio = np.max(np.maximum(reported / scatter, scatter / reported))
    return (
        f"{scatter[0]:.4f}, {scatter[1]:.4f} | {reported[0]:.4f}, {reported[1]:.4f} "
        f"({ratio:.1f}x) | {bound[0]:.3f}, {bound[1]:.3f} | {bias[0]:+.3f}, {bias[1]:+.3f}"
    )


def sphere(table: dict[str, Any]) -> str:
    scene = replace(parse_scene_table(table)[0], target="sphere")
    failed = []
    for index in (1, 2, 3):
        for pose in SPHERE_POSES:
            try:
                mv.fit_sphere(scene.render(index, pose, seed=1))
            except mv.FeatureNotFound as exc:
                failed.append(f"m{index}: {str(exc).split(':')[0]}")
    return "found (9/9)" if not failed else f"{9 - len(failed)}/9; " + "; ".join(sorted(set(failed)))


def main() -> None:
    print(
        "| key alone | m1 centre scatter (px) | reported std (px) | bias bound (px) | bias (px) "
        "| calibration sphere |"
    )
    print("|---|---|---|---|---|---|")
    rows = [("none (default scene)", {})]
    rows += [(f"`{k} = {v}`", {k: v}) for k, v in REALISTIC.items()]
    rows.append(("all (`preset = realistic`)", {"preset": "realistic"}))
    for name, table in rows:
        print(f"| {name} | {end_face(table)} | {sphere(table)} |")


if __name__ == "__main__":
    main()

"""Pose planning: the visiting order of `thermoflow plan` against LKH (elkai, an independent
TSP solver) on the same weighted angular travel, and the plan's own coverage check.

Our tour is an open path from the up pose; LKH solves closed tours, so a dummy node joins
the start at no cost and every other pose at one large constant: the best closed tour is
then the best open path from the start plus that constant."""
import json

import elkai
import numpy as np
import pytest

from conftest import thermoflow

BIG = 10_000_000


def travel(p, q, w):
    return w[0] * abs(p[0] - q[0]) + w[1] * abs(p[1] - q[1])


def path_cost(poses, order, w):
    return sum(travel(poses[a], poses[b], w) for a, b in zip(order, order[1:]))


def lkh_path(poses, w):
    n = len(poses)
    m = [[0] * (n + 1) for _ in range(n + 1)]
    for i in range(n):
        for j in range(n):
            m[i][j] = int(round(1000 * travel(poses[i], poses[j], w)))
        m[i][n] = m[n][i] = 0 if i == 0 else BIG
    cycle = elkai.DistanceMatrix(m).solve_tsp(runs=20)[:-1]
    k = cycle.index(n)
    cycle = cycle[k + 1:] + cycle[:k]  # starts next to the dummy
    if cycle[0] != 0:
        cycle.reverse()
    assert cycle[0] == 0
    return path_cost(poses, cycle, w)


def ours(tmp_path, poses, w, extra=()):
    f = tmp_path / "poses.csv"
    f.write_text("yaw_deg,pitch_deg\n" + "".join(f"{y!r},{p!r}\n" for y, p in poses))
    out = thermoflow("plan", "--poses", f, "--weights", f"{w[0]},{w[1]}", "--json", *extra).stdout
    plan = json.loads(out)
    got = [(q["yaw_deg"], q["pitch_deg"]) for q in plan["poses"]]
    assert got[0] == poses[0] and sorted(got) == sorted(poses)
    return plan["travel_deg"], plan


@pytest.mark.parametrize("n,seed,w", [(10, 0, (1, 1)), (25, 1, (1, 1)), (40, 2, (1, 2)), (60, 3, (2, 1)), (60, 4, (1, 1))])
def test_tour_within_2_percent_of_lkh(tmp_path, n, seed, w):
    rng = np.random.default_rng(seed)
    poses = [(0.0, 0.0)] + [(float(rng.uniform(0, 360)), float(rng.uniform(20, 150))) for _ in range(n - 1)]
    mine, _ = ours(tmp_path, poses, w)
    best = lkh_path(poses, w)
    print(f"n={n} w={w}: ours {mine:.1f}°, LKH {best:.1f}° ({mine / best - 1:+.2%})")
    assert mine <= best * 1.02 + 1e-6


def test_seed_example(tmp_path):
    """The seed's setting (50°×60° FoV, 360°×150° range, 5 % overlap): full coverage with
    fewer than the seed's 29 poses, and a tour within 2 % of LKH's."""
    plan = json.loads(thermoflow("plan", "--fov", "50x60", "--rom", "360x150", "--overlap", "0.05", "--json").stdout)
    poses = [(q["yaw_deg"], q["pitch_deg"]) for q in plan["poses"]]
    assert plan["uncovered"] == 0 and plan["coverage_samples"] >= 100_000
    assert plan["min_neighbour_overlap"] >= 0.05
    assert len(poses) < 29
    best = lkh_path(poses, (1, 1))
    print(f"seed example: {len(poses)} poses, ours {plan['travel_deg']:.1f}°, LKH {best:.1f}°")
    assert plan["travel_deg"] <= best * 1.02 + 1e-6

"""Where and why a mission touches the wall (issue 5 diagnosis): reads a `mauv mission` run folder.

Usage: .venv/bin/python benchmarks/bend_contacts.py RUN_FOLDER [--world lab] [--design r1]
Prints one JSON line: the contact episodes up to the end of the mission (``guidance.done``), per
primitive (and per leg: out, back), with where on the hull they touch (body frame, mm) and, in the bends, how the hull
sits: its *lead* — the angle of the body axis (taken along the direction of travel) from the pipe
tangent at the body origin, towards the inside of the bend positive — and its offset from the
centreline towards the inside of the bend (mm), over all bend samples and at the contacts, and
which wall (inner or outer) the contacts in a bend touch.

Force budget (``bends.force_budget``, N, means over the bend samples, components towards the bend
centre): a hull moving at surge u on a path of curvature κ needs the lateral force m₁₁ u² κ
(m₁₁ the surge mass with added mass: the m₁₁ u r term of the body-frame sway equation, Fossen
2011 eq. 6.42 with M diagonal), supplied by the contact force, the in-pipe lateral force and the
thrusters (logged), and by the hull's own sway hydrodynamics (damping and lift of the sideslip:
the rest). ``steady_turn`` gives, from the design's model, the sideslip angle at which the hull's
hydrodynamics alone would supply it in a steady turn of the bend's radius, at a few speeds
(:func:`mauv.vehicle.maneuvering.steady_turn_sideslip`).

Geometry for reading the numbers: a straight hull tangent to a bend of centreline radius R has
its ends d²/(2R) outward of the arc (d = 107 mm, the duct tips of r1, in the lab's 240 mm bends:
24 mm against a centred clearance of 20 mm). Shifting the hull inward by about half of that
centres the chord; a lead α swings the tail a further d·sin α outward (5°: 9 mm).
"""

from __future__ import annotations

import argparse
import json
import math
from collections import Counter
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq

from mauv.core import quaternion as quat
from mauv.vehicle.design import build_params, load_design
from mauv.vehicle.maneuvering import steady_turn_sideslip
from mauv.world.network import load_world


def _vec(cols, name, axes):
    return np.stack([cols[f"{name}.{a}"] for a in axes], axis=1)


def force_budget(cols, bend, inward, rot, m11: float) -> dict:
    """Mean lateral forces (N, towards the bend centre) over the ``bend`` samples (module docstring)."""
    u = cols["plant.velocity.u"]
    kappa = np.linalg.norm(np.gradient(_vec(cols, "plant.tangent", "ned"), cols["plant.s"], axis=0), axis=1)
    thrust = np.einsum("nij,nj->ni", rot, _vec(cols, "plant.wrench_thrusters", "xyz"))
    parts = {"contact": _vec(cols, "plant.contact_force", "ned"), "in_pipe_lateral": _vec(cols, "plant.lateral_force", "ned"),
             "thrusters": thrust}
    budget = {"required": float(np.mean((m11 * u * u * kappa)[bend]))}
    budget.update({k: float(np.mean(np.sum(v * inward, axis=1)[bend])) for k, v in parts.items()})
    budget["hull_hydrodynamics_rest"] = budget["required"] - sum(budget[k] for k in parts)
    return budget


def analyse(run: Path, world: str = "lab", design: str = "r1") -> dict:
    table = pq.read_table(run / "log.parquet")
    cols = {n: table.column(n).to_numpy() for n in table.column_names}
    time = cols[table.column_names[0]]
    done = np.flatnonzero(cols["guidance.done"] > 0.5)
    end = time[done[0]] if done.size else time[-1]
    inside = time <= end
    network = load_world(world)
    kinds = [p.kind for p in network.primitives]
    names = [p.pipe or p.node for p in network.primitives]
    prim = cols["plant.primitive"].astype(int)
    phase = cols["guidance.phase"]
    contact = cols["plant.contact"] > 0.5
    starts = np.flatnonzero(np.diff(np.r_[0, contact.astype(int)]) == 1)
    starts = starts[inside[starts]]
    q = _vec(cols, "plant.attitude", "wxyz")
    p = _vec(cols, "plant.position", "ned")
    rot = np.asarray(quat.rotation_matrix(q))                       # body → NED, (N, 3, 3)
    body_x = rot[:, :, 0]
    point_b = np.einsum("nji,nj->ni", rot[starts], _vec(cols, "plant.contact_point", "ned")[starts] - p[starts])
    ref_t = _vec(cols, "guidance.reference_tangent", "ned")
    tangent = _vec(cols, "plant.tangent", "ned")
    tangent = tangent * np.sign(np.sum(tangent * ref_t, axis=1))[:, None]   # along the travel
    travel_x = body_x * np.sign(np.sum(body_x * ref_t, axis=1))[:, None]   # reverse legs: −x
    offset = p - _vec(cols, "plant.centerline", "ned")
    turning = np.gradient(tangent, time, axis=0)
    rate = np.linalg.norm(turning, axis=1)
    inward = turning / np.maximum(rate, 1e-12)[:, None]
    bend = inside & np.array([kinds[i] == "arc" for i in prim]) & (rate > 0.05)
    lead = np.degrees(np.arcsin(np.clip(np.sum(travel_x * inward, axis=1), -1.0, 1.0)))
    # the wall touched: the contact force pushes the hull off the wall, so it points inward of the
    # bend at the OUTER wall and outward at the inner one
    outer = np.sum(_vec(cols, "plant.contact_force", "ned") * inward, axis=1) > 0.0
    inward_mm = 1e3 * np.sum(offset * inward, axis=1)

    def stats(x):
        return {"mean": float(np.mean(x)), "p5": float(np.percentile(x, 5)), "p95": float(np.percentile(x, 95))} if len(x) else None

    per_primitive = {}
    for i, n in sorted(Counter(prim[starts].tolist()).items()):
        at = starts[prim[starts] == i]
        row = {"kind": kinds[i], "contacts": n,
               "contacts_out_back": [int(np.sum(phase[at] < 0.5)), int(np.sum(phase[at] >= 0.5))],
               "hull_point_body_mm": np.round(np.median(1e3 * point_b[prim[starts] == i], axis=0), 1).tolist()}
        if kinds[i] == "arc":
            here = bend & (prim == i)
            on = at[bend[at]]
            row.update({"outer_wall_contacts": int(np.sum(outer[on])), "inner_wall_contacts": int(np.sum(~outer[on])),
                        "lead_deg": stats(lead[here]), "lead_deg_at_contacts": stats(lead[on]),
                        "inward_offset_mm": stats(inward_mm[here]),
                        "inward_offset_mm_at_contacts": stats(inward_mm[on])})
        per_primitive[names[i]] = row
    vp = build_params(load_design(design))
    m11 = float(np.asarray(vp.m_rb)[0, 0] + np.asarray(vp.m_a)[0, 0])
    radius = float(np.median([p.bend_radius for p in network.primitives if p.kind == "arc"]))
    return {"run": str(run), "mission_end_s": float(end), "contacts": int(len(starts)),
            "hull_x_mm_histogram": np.histogram(1e3 * point_b[:, 0], bins=[-200, -100, -50, 0, 50, 100, 200])[0].tolist(),
            "bends": {"lead_deg": stats(lead[bend]), "inward_offset_mm": stats(inward_mm[bend]),
                      "force_budget": force_budget(cols, bend, inward, rot, m11)},
            "steady_turn": {"bend_radius_m": radius,
                            "sideslip_deg": {f"{v:g} m/s": math.degrees(steady_turn_sideslip(vp, v, radius))
                                             for v in (0.01, 0.05, 0.2)}},
            "per_primitive": per_primitive}


if __name__ == "__main__":
    ap = argparse.ArgumentParser()
    ap.add_argument("run", type=Path)
    ap.add_argument("--world", default="lab")
    ap.add_argument("--design", default="r1")
    a = ap.parse_args()
    print(json.dumps(analyse(a.run, a.world, a.design)))

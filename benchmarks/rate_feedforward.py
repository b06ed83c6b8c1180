"""The rate feed-forward experiment of docs/mission.md (issue 5): the default lab mission (r1,
segmented, seed 0) with the guidance's rate feed-forward off and on, for three attitude leads, and
shorter attitude leads without the feed-forward.

Usage: .venv/bin/python benchmarks/rate_feedforward.py [variant ...]   (default: all)
Variants with bend chords fly a longer mission (8–16 stops per bend): 7–15 min each on 2 shared cores.
Prints one JSON line per variant: radial RMS / max (mm), contacts, attitude RMS per axis (deg).
"""

from __future__ import annotations

import json
import sys
import time

from mauv.core.config import enable_compilation_cache
from mauv.mission.metrics import acceptance
from mauv.mission.runner import prepare_mission, run_mission

VARIANTS = {
    "off": {},
    "ff_lead0.3": {"rate_feedforward": 1.0, "attitude_lead": 0.3},
    "ff_lead0.1": {"rate_feedforward": 1.0, "attitude_lead": 0.1},
    "ff_lead0": {"rate_feedforward": 1.0, "attitude_lead": 0.0},
    # the attitude lead alone (the mission default is 0.3 s): in the lab's bends the hull was
    # measured to lead the pipe tangent by 2–4° (benchmarks/bend_contacts.py), so shorter and
    # longer leads are tried
    "lead0.15": {"attitude_lead": 0.15},
    "lead0": {"attitude_lead": 0.0},
    "lead0.45": {"attitude_lead": 0.45},
    "lead0.6": {"attitude_lead": 0.6},
    # the bend contacts come from the line-of-sight heading correction of an outward drift
    # (docs/mission.md "Where the hull touches"): less heading per millimetre, or a stronger integral
    "look0.2": {"lookahead": 0.2},
    "ilos0.6": {"integral_gain": 0.6},
}
#: Variants of the reference (keys of build_reference), flown with the default guidance or, where
#: given, with these guidance options (keys of guidance_params) too.
REFERENCE_VARIANTS = {
    # the bend line for a hull turned 4° nose-in, the rotation measured at the contacts
    "crab4": {"bend_crab_deg": 4.0},
    # every bend flown as N chords, stop and turn in place at each vertex (docs/mission.md "Bends
    # flown as chords"); the chords' lookahead, and a dwell at each stop so the hull turns at rest
    "chords8": {"bend_chords": 8},
    "chords16": {"bend_chords": 16},
    "chords16_dwell1": {"bend_chords": 16},
    "chords16_dwell1_look0.2": {"bend_chords": 16, "chord_lookahead": 0.2},
}
REFERENCE_VARIANT_GUIDANCE = {
    "chords16_dwell1": {"stop_dwell": 1.0},
    "chords16_dwell1_look0.2": {"stop_dwell": 1.0},
}


def main(names: list[str]) -> None:
    enable_compilation_cache()
    for name in names or list(VARIANTS) + list(REFERENCE_VARIANTS):
        guidance = VARIANTS.get(name, REFERENCE_VARIANT_GUIDANCE.get(name))
        reference = REFERENCE_VARIANTS.get(name)
        mission = prepare_mission("lab", "r1", guidance_options=guidance, reference_options=reference)
        t0 = time.perf_counter()
        run = run_mission(mission, seed=0)
        checks = acceptance(run.metrics)["checks"]
        print(json.dumps({"variant": name, "options": {**(guidance or {}), **(reference or {})},
                          "wall_s": time.perf_counter() - t0, **{k: c["value"] for k, c in checks.items()}},
                         default=float), flush=True)


if __name__ == "__main__":
    main(sys.argv[1:])

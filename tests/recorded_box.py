"""The box a committed robust result was designed over, read from the copy its folder keeps (not package code).

A robust result's folder holds the uncertainty file it was designed on (``uncertainty.toml``) and, in
``robust.json``, the point of every worst plant its search found. The file in ``tuning/`` may have changed since
(its sensitivity entry did: ``sensor.sensitivity_v_per_m``, which the controller is calibrated to and which the
loader now refuses, became ``sensor.sensitivity_factor``), so the tests read the copy with ``tomllib`` alone, as
plain data: the worst plants must hold the base model's values at their points, the points inside the scaled box.
"""

from __future__ import annotations

import json
import tomllib
from pathlib import Path

import numpy as np

from shfes_opt.components.sensor import OPTIONAL_KEYS
from shfes_opt.inputs.data import DEFAULT_MODEL
from shfes_opt.inputs.model import load_model


def _values(model) -> dict:
    return {**{k: v for k, (v, _) in OPTIONAL_KEYS.items()}, **{p.key: p.value for p in model.provenance}}


def check_worst_plants(folder: Path, box_scale: float) -> list[str]:
    """Check every worst plant of ``folder``'s last round against the box its folder records; returns the files."""
    box = tomllib.loads((folder / "uncertainty.toml").read_text())["parameters"]
    last = json.loads((folder / "robust.json").read_text())["rounds"][-1]
    points = {row["file"]: row["x"] for row in last["search"] if row["file"]}
    base = _values(load_model(DEFAULT_MODEL))
    for f, x in points.items():
        assert set(x) == set(box), f
        got = _values(load_model(folder / f))
        for key, q in box.items():
            nominal = 1.0 if q["kind"] == "factor" else 0.0
            lo, hi = (nominal + box_scale * (q[end]["value"] - nominal) if q.get("scales", True) else q[end]["value"]
                      for end in ("lo", "hi"))
            assert lo - 1e-12 <= x[key] <= hi + 1e-12, (f, key)
            want = base[key] * x[key] if q["kind"] == "factor" else base[key] + x[key]
            assert np.isclose(got[key], want, rtol=1e-12, atol=0), (f, key, got[key], want)
    return sorted(points)

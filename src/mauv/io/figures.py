"""PNG figures of a plant run: pose, velocities, rotors, thrust, battery (matplotlib, Agg)."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from mauv.sim.runner import SimResult  # noqa: E402

#: figure name → list of panels; a panel is (title, y label, [(signal, component index or None, legend)])
PANELS = {
    "pose": [
        ("Position (NED)", "m", [("plant.position", i, n) for i, n in enumerate("ned")]),
        ("Attitude (ZYX Euler)", "deg", [("plant.euler", i, n) for i, n in enumerate(("roll", "pitch", "yaw"))]),
    ],
    "velocity": [
        ("Linear body velocity", "m/s", [("plant.velocity", i, n) for i, n in enumerate("uvw")]),
        ("Angular body velocity", "rad/s", [("plant.velocity", 3 + i, n) for i, n in enumerate("pqr")]),
    ],
    "rotors": [
        ("Rotor speed", "rad/s", "plant.rotor_speed"),
        ("Throttle", "-", "plant.throttle"),
    ],
    "thrust": [
        ("Thrust", "N", "plant.thrust"),
        ("Shaft torque", "N·m", "plant.shaft_torque"),
        ("Electrical power", "W", "plant.electrical_power"),
    ],
    "battery": [
        ("Battery voltage", "V", [("plant.battery_voltage", None, "terminal"), ("plant.battery_ocv", None, "open circuit")]),
        ("Battery current", "A", [("plant.battery_current", None, "current")]),
        ("Charge drawn", "mAh", [("plant.battery_charge", None, "drawn")]),
    ],
}


def _series(result: SimResult, spec):
    """Expand a panel spec into (values, legend) pairs; a bare signal name means every component."""
    if isinstance(spec, str):
        values = result.signals[spec]
        return [(values[:, i], f"#{i}") for i in range(values.shape[1])]
    out = []
    for signal, index, legend in spec:
        values = result.signals[signal]
        values = values if index is None else values[:, index]
        if signal == "plant.euler":
            values = np.degrees(values)
        if signal == "plant.battery_charge":
            values = values / 3.6
        out.append((values, legend))
    return out


def write_figures(results: dict[str, SimResult], folder: Path, title: str, panels: dict | None = None) -> list[Path]:
    """One PNG per entry of ``panels`` (default :data:`PANELS`); several variants are overlaid (solid, dashed, …)."""
    folder.mkdir(parents=True, exist_ok=True)
    styles = ["-", "--", ":", "-."]
    paths = []
    for name, figure_panels in (PANELS if panels is None else panels).items():
        fig, axes = plt.subplots(len(figure_panels), 1, figsize=(9, 2.6 * len(figure_panels)), sharex=True, squeeze=False)
        for ax, (panel_title, unit, spec) in zip(axes[:, 0], figure_panels):
            for style, (variant, result) in zip(styles, results.items()):
                for color, (values, legend) in enumerate(_series(result, spec)):
                    label = legend if len(results) == 1 else f"{legend} ({variant})"
                    ax.plot(result.time, values, style, color=f"C{color}", label=label, lw=1.2)
            ax.set_title(panel_title, fontsize=10)
            ax.set_ylabel(unit)
            ax.grid(alpha=0.3)
            ax.legend(fontsize=7, ncol=4, loc="best")
        axes[-1, 0].set_xlabel("time (s)")
        fig.suptitle(f"{title}: {name}", fontsize=11)
        fig.tight_layout()
        path = folder / f"{name}.png"
        fig.savefig(path, dpi=110)
        plt.close(fig)
        paths.append(path)
    return paths

"""Figures of simulation results."""

from __future__ import annotations

from typing import Sequence

import matplotlib.pyplot as plt

from .simulator.result import SimulationResult

QUANTITIES = (("pressure", "pressure [mmHg]"), ("flow", "flow [mL/s]"), ("area", "area [cm$^2$]"))


def plot_waveforms(results: Sequence[SimulationResult], labels: Sequence[str] | None = None,
                   location: int = 1):
    """Pressure, flow and area over one cycle in every vessel.

    Parameters
    ----------
    results : sequence of SimulationResult
        One line per result.
    labels : sequence of str, optional
        Legend entries.
    location : int
        0 proximal, 1 midpoint, 2 distal.

    Returns
    -------
    matplotlib.figure.Figure
    """
    labels = labels or [r.model for r in results]
    names = results[0].vessel_names
    fig, axes = plt.subplots(3, len(names), figsize=(3.6 * len(names), 7.5), sharex=True,
                             squeeze=False)
    for row, (key, ylabel) in enumerate(QUANTITIES):
        for col, name in enumerate(names):
            ax = axes[row, col]
            for result, label in zip(results, labels):
                ax.plot(result.t, getattr(result, key)[col, location], label=label)
            if row == 0:
                x = results[0].x[col, location]
                ax.set_title(f"{name}, x = {x:.2f} cm")
            if col == 0:
                ax.set_ylabel(ylabel)
            if row == 2:
                ax.set_xlabel("t [s]")
    axes[0, 0].legend(fontsize="small")
    fig.tight_layout()
    return fig

"""Paper-style multi-panel figures: one column per variant (or task), one row per signal group.

Signals are drawn the way the paper's plots show them: Delta-position and Delta-attitude of the AM,
the haptic feedback force/torque, the master command or handle displacement, rotor thrusts with
T_max. Colours follow x/y/z = C0/C1/C2 throughout.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from teleop.logtools import _plt, _save

XYZ = ("x", "y", "z")
RPY = ("roll", "pitch", "yaw")


@dataclass
class Row:
    """One row of panels: a y label and, per column, an (N, k) array on that column's time base."""

    ylabel: str
    data: Sequence[np.ndarray]
    labels: Sequence[str] = XYZ
    hlines: Sequence[tuple[float, str]] = ()  # (value, label) drawn dashed in every column
    styles: Sequence[str] = field(default_factory=tuple)  # optional per-series line styles


def panels(path: str | Path, times: Sequence[np.ndarray], rows: Sequence[Row], *,
           col_titles: Sequence[str] = (), title: str = "",
           spans: Sequence[Sequence[tuple[float, float, str]]] = ()) -> Path:
    """Grid of len(rows) x len(times) axes with shared x per column; ``spans`` shade time windows."""
    plt = _plt()
    nr, nc = len(rows), len(times)
    fig, axes = plt.subplots(nr, nc, sharex="col", figsize=(4.6 * nc + 1.0, 1.7 * nr + 1.0), squeeze=False)
    for j, t in enumerate(times):
        for i, row in enumerate(rows):
            ax = axes[i, j]
            y = np.asarray(row.data[j], dtype=float).reshape(len(t), -1)
            for k in range(y.shape[1]):
                style = row.styles[k] if k < len(row.styles) else "-"
                lab = row.labels[k] if k < len(row.labels) else None
                ax.plot(t, y[:, k], style, lw=1.0, label=lab)
            for val, lab in row.hlines:
                ax.axhline(val, color="k", ls="--", lw=0.9, label=lab)
            if j < len(spans):
                for t0, t1, _ in spans[j]:
                    ax.axvspan(t0, t1, color="0.85", alpha=0.5, lw=0)
            ax.grid(True, alpha=0.3)
            if j == 0:
                ax.set_ylabel(row.ylabel, fontsize=9)
            if j == nc - 1 and (y.shape[1] > 1 or row.hlines):
                ax.legend(loc="upper left", bbox_to_anchor=(1.0, 1.0), fontsize=7, frameon=False)
        if j < len(col_titles):
            axes[0, j].set_title(col_titles[j], fontsize=10)
        axes[-1, j].set_xlabel("t [s]")
    if title:
        fig.suptitle(title, fontsize=11)
    return _save(fig, path)


def deg(x: np.ndarray) -> np.ndarray:
    return np.degrees(x)

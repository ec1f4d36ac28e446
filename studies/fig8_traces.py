"""The friction estimate through the 6-12 s hold under model error (beside Fig. 8).

    python studies/fig8_traces.py docs/studies/ffhat_hold_traces.png

Reruns a few samples of studies/observer_robustness.toml (the extremes of each factor,
one factor at a time, with compensation) keeping their histories, and draws f_f hat and
the true f_f of cylinder 1 from 4 to 13 s. About 10 s on 2 cores.
"""

from __future__ import annotations

import sys
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

HERE = Path(__file__).resolve().parent
CASES = [  # (label, friction_factor, payload_factor, deadzone_factor)
    ("exact model", 1.0, 1.0, 1.0),
    ("plant friction x0.8", 0.8, 1.0, 1.0),
    ("plant friction x1.2", 1.2, 1.0, 1.0),
    ("payload x0.5", 1.0, 0.5, 1.0),
    ("payload x1.5", 1.0, 1.5, 1.0),
    ("dead zone x0.7", 1.0, 1.0, 0.7),
    ("dead zone x1.3", 1.0, 1.0, 1.3),
]


def _trace(case):
    import os

    os.environ["HYDROCASCADE_PIPELINE"] = "0"
    from hydrocascade.sim import Simulation
    from hydrocascade.studies import load_study

    label, ff, pf, dz = case
    study = load_study(HERE / "observer_robustness.toml")
    for i in range(len(study)):
        v = study.sample_values(i)[0]
        if (v["controller.friction_compensation"] and v["friction_factor"] == ff
                and v["payload_factor"] == pf and v["deadzone_factor"] == dz):
            break
    else:  # pragma: no cover
        raise LookupError(case)
    res = Simulation(study.sample(i).config).run(keep_history=True)
    h = res.history
    sel = (h["time"] >= 4.0) & (h["time"] <= 13.0)
    return (label, i, h["time"][sel], h["/controller/state"]["f_friction_estimate"][sel, 0],
            h["/cylinder/state"]["f_friction"][sel, 0])


def main(out: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    with ProcessPoolExecutor(2) as ex:
        traces = list(ex.map(_trace, CASES))
    fig, axes = plt.subplots(1, 3, figsize=(15, 4.6), sharey=True)
    groups = [("friction", [0, 1, 2]), ("payload", [0, 3, 4]), ("dead zone", [0, 5, 6])]
    for ax, (what, idx) in zip(axes, groups, strict=True):
        for k, j in enumerate(idx):
            label, i, t, fh, ff = traces[j]
            c = f"C{k}"
            ax.plot(t, fh, color=c, lw=1.6, label=f"{label}: f_f hat (sample {i})")
            ax.plot(t, ff, color=c, lw=1.0, ls="--", label=f"{label}: true f_f")
        ax.axvspan(6.0, 12.0, color="0.92", zorder=0)
        ax.set_title(f"plant {what} differs from the model", fontsize=10)
        ax.set_xlabel("t [s]")
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=7, loc="lower left")
    axes[0].set_ylabel("cylinder 1 friction [N]")
    fig.suptitle("friction estimate through the hold (shaded, 6-12 s), with compensation",
                 fontsize=11)
    fig.tight_layout()
    Path(out).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=120)
    for label, i, t, fh, ff in traces:
        sel6, sel12 = (t >= 6.0) & (t < 6.1), (t >= 11.9) & (t < 12.0)
        print(f"{label:22s} sample {i:3d}: f_f hat {fh[sel6].mean():7.1f} -> "
              f"{fh[sel12].mean():7.1f} N, true {ff[sel6].mean():7.1f} -> "
              f"{ff[sel12].mean():7.1f} N")


if __name__ == "__main__":
    main(sys.argv[1] if len(sys.argv) > 1 else "ffhat_hold_traces.png")

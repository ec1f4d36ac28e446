"""Reproduce the tables of docs/controller.md: what the controller's choices cost.

    python scripts/controller_choices.py

Runs the paper's 24 s experiment (no logs) for each variant, with and without
friction compensation, and prints RMS and maximum |q1 - q_d1| in mrad.
"""

from hydrocascade.config import load_config
from hydrocascade.sim import Simulation

VARIANTS = {
    "default (df_Hd/dt by difference)": [],
    "df_Hd/dt = 0": ["controller.fhd_derivative='zero'"],
    "no dead-zone inverse": ["controller.deadzone_inverse=false"],
    "realistic sensors": ["sensors.encoder_counts=20000", "sensors.velocity_filter=50",
                          "sensors.pressure_noise=2e3", "sensors.pressure_range=100e5"],
    "one sample delay": ["sensors.delay_samples=1"],
}


def main() -> None:
    print(f"{'variant':<36} {'compensation':<13} {'RMS mrad':>9} {'max mrad':>9}  per phase RMS")
    for name, overrides in VARIANTS.items():
        for comp in (True, False):
            cfg = load_config(overrides=overrides +
                              [f"controller.friction_compensation={str(comp).lower()}"])
            res = Simulation(cfg).run()
            j = res.metrics["joints"]["shoulder"]
            ph = " / ".join(f"{v['rms_error'] * 1e3:.3f}" for v in j["phases"].values())
            print(f"{name:<36} {'with' if comp else 'without':<13} "
                  f"{j['rms_error'] * 1e3:9.4f} {j['max_abs_error'] * 1e3:9.3f}  {ph}"
                  + ("" if res.status == "ok" else f"  [{res.status}]"))


if __name__ == "__main__":
    main()

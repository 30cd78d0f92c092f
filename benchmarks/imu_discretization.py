"""IMU integration schemes against the simulator's exact motion (accuracy, not speed).

    python benchmarks/imu_discretization.py [--duration 8] [--rates 200 1000]

Exact (noise-free, bias-free) instantaneous samples of the ``calib-aprilgrid`` sweep; camera
intervals of 50 ms from 2 s on (frame times between samples); per scheme the RMS and the largest
error of the preintegrated deltas (rotation, velocity, position, in the first state's body frame)
against the true ones. Schemes, each handed to gtsam's ``integrateMeasurement`` (forward Euler):

- ``mean``: the mean of two consecutive samples (piecewise-linear signal) as given,
- ``left``: the left sample held over the sample interval,
- ``estimator``: what ``ImuInterval.integrate`` does (the mean, the accelerometer value rotated by
  half the step's rotation),
- ``estimator+coning``: that plus the coning term ``dt^2/12 w0 x w1`` in the rotation.

Prints a table and writes benchmarks/results/imu_discretization.json.
"""

from __future__ import annotations

import argparse
import dataclasses
import itertools
import json
from pathlib import Path
from typing import Any

import gtsam
import numpy as np

from tagvio.estimator.imu import ImuBuffer, ImuInterval, preintegration_params
from tagvio.geometry.lie import so3_log
from tagvio.io.calibration import ImuCalibration
from tagvio.sim import load_scenario
from tagvio.sim.build import imu_times_ns, make_motion, seconds
from tagvio.sim.imu import clean_imu

OUT = Path(__file__).resolve().parent / "results" / "imu_discretization.json"
SCHEMES = ("mean", "left", "estimator", "estimator+coning")


def _integrate(scheme: str, iv: ImuInterval, buf: ImuBuffer, params: Any) -> Any:
    zero = gtsam.imuBias.ConstantBias()
    if scheme == "estimator":
        return iv.integrate(params, zero)
    pim = gtsam.PreintegratedCombinedMeasurements(params, zero)
    if scheme == "left":
        ts, gs, acc = buf.window(iv.t0_ns - 10**8, iv.t1_ns)
        brk = np.concatenate([[iv.t0_ns], ts[(ts > iv.t0_ns) & (ts < iv.t1_ns)], [iv.t1_ns]])
        for a, b in itertools.pairwise(brk):
            i = int(np.searchsorted(ts, a, side="right")) - 1
            pim.integrateMeasurement(acc[i], gs[i], float(b - a) * 1e-9)
        return pim
    if scheme == "mean":
        for k in range(iv.dt.size):
            pim.integrateMeasurement(iv.accel[k], iv.gyro[k], float(iv.dt[k]))
        return pim
    # estimator+coning: the gyroscope at the break points from the sub-interval means (exact for
    # the piecewise-linear signal: w_{k+1} = 2 mean_k - w_k, started at the interpolated w(t0))
    accel = iv.accel_at_mid_rotation(zero)
    w = buf.gyro_at(iv.t0_ns)
    assert w is not None
    for k in range(iv.dt.size):
        dt = float(iv.dt[k])
        w1 = 2.0 * iv.gyro[k] - w
        phi = iv.gyro[k] * dt + dt * dt / 12.0 * np.cross(w, w1)
        pim.integrateMeasurement(accel[k], phi / dt, dt)
        w = w1
    return pim


def one_rate(rate_hz: float, duration_s: float) -> dict[str, Any]:
    sc = load_scenario("calib-aprilgrid")
    sc = dataclasses.replace(sc, imu=dataclasses.replace(sc.imu, rate_hz=rate_hz), duration_s=duration_s)
    motion = make_motion(sc)
    t = imu_times_ns(sc)
    buf = ImuBuffer()
    buf.add_data(clean_imu(t, motion.evaluate(seconds(sc, t)), sc.gravity))
    params = preintegration_params(ImuCalibration(1.7e-4, 1.9e-5, 2e-3, 3e-3, gravity_magnitude=sc.gravity))
    g_w = np.array([0.0, 0.0, -sc.gravity])
    frames = sc.start_time_ns + 2_012_345_678 + 50_000_000 * np.arange(int((duration_s - 2.1) / 0.05))
    errs: dict[str, list[tuple[float, float, float]]] = {s: [] for s in SCHEMES}
    for t0, t1 in itertools.pairwise(frames):
        iv = buf.interval(int(t0), int(t1))
        assert iv is not None
        m = motion.evaluate(seconds(sc, np.array([t0, t1])))
        R0, dt = m.R_w_b[0], (t1 - t0) * 1e-9
        dR = R0.T @ m.R_w_b[1]
        dv = R0.T @ (m.v_w_b[1] - m.v_w_b[0] - g_w * dt)
        dp = R0.T @ (m.p_w_b[1] - m.p_w_b[0] - m.v_w_b[0] * dt - 0.5 * g_w * dt * dt)
        for s in SCHEMES:
            pim = _integrate(s, iv, buf, params)
            errs[s].append(
                (
                    float(np.degrees(np.linalg.norm(so3_log(dR.T @ pim.deltaRij().matrix())))),
                    float(np.linalg.norm(np.asarray(pim.deltaVij()) - dv)),
                    float(np.linalg.norm(np.asarray(pim.deltaPij()) - dp)),
                )
            )
    out: dict[str, Any] = {"rate_hz": rate_hz, "intervals": len(frames) - 1, "schemes": {}}
    for s, e in errs.items():
        a = np.asarray(e)
        rms, mx = np.sqrt((a**2).mean(axis=0)), a.max(axis=0)
        out["schemes"][s] = {
            "rot_deg": {"rms": rms[0], "max": mx[0]},
            "dv_mm_s": {"rms": rms[1] * 1e3, "max": mx[1] * 1e3},
            "dp_mm": {"rms": rms[2] * 1e3, "max": mx[2] * 1e3},
        }
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--duration", type=float, default=8.0, help="seconds of the sweep")
    ap.add_argument("--rates", type=float, nargs="+", default=[200.0, 1000.0])
    args = ap.parse_args()
    results = [one_rate(r, args.duration) for r in args.rates]
    print(f"{'rate':>6} {'scheme':<17} {'rot rms/max deg':>19} {'dv rms/max mm/s':>19} {'dp rms/max mm':>19}")
    for r in results:
        for s, e in r["schemes"].items():
            cols = [f"{e[k]['rms']:.2e}/{e[k]['max']:.2e}" for k in ("rot_deg", "dv_mm_s", "dp_mm")]
            print(f"{r['rate_hz']:>6.0f} {s:<17} {cols[0]:>19} {cols[1]:>19} {cols[2]:>19}")
    OUT.parent.mkdir(parents=True, exist_ok=True)
    OUT.write_text(json.dumps({"duration_s": args.duration, "rates": results}, indent=1))
    print(f"wrote {OUT}")


if __name__ == "__main__":
    main()

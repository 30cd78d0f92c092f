"""I/O benchmark: messages per second reading IMU and images from bags (ROS 1, ROS 2 sqlite3, ROS 2 mcap)
and from an EuRoC folder, and the memory of streaming a bag of 10,000 images of 752x480 mono8.

    python benchmarks/io_bench.py            # full sizes (about 3.6 GB of temporary bag for the memory run)
    python benchmarks/io_bench.py --quick    # small sizes, seconds

Prints a table and writes benchmarks/results/io_bench.json. The memory run streams the big bag in a
child process (so its peak RSS is its own) decoding every image, samples the resident set every 500
records, and reports tracemalloc's peak of Python/numpy allocations.
"""

from __future__ import annotations

import argparse
import json
import platform
import resource
import shutil
import subprocess
import sys
import tempfile
import time
import tracemalloc
from pathlib import Path

import numpy as np

from tagvio.io.bag import BagSource, BagWriter
from tagvio.io.records import ImageMessage, ImuData

T0 = 1_403_715_273_262_142_976
H, W = 480, 752


def _images(n: int, seed: int = 0):
    rng = np.random.default_rng(seed)
    base = rng.integers(0, 256, (H, W), dtype=np.uint8)
    for k in range(n):
        img = base.copy()
        img[k % H, :] = k % 256  # distinct images without the cost of n random draws
        yield img


def write_bag(path: Path, fmt: str, n_imu: int, n_img: int) -> float:
    rng = np.random.default_rng(1)
    t = T0 + np.arange(n_imu, dtype=np.int64) * 5_000_000
    imu = ImuData(t, rng.normal(size=(n_imu, 3)), rng.normal(size=(n_imu, 3)))
    t0 = time.perf_counter()
    with BagWriter(path, fmt) as w:  # type: ignore[arg-type]
        i = 0
        for k, img in enumerate(_images(n_img)):
            t_img = T0 + k * 50_000_000
            while i < n_imu and t[i] <= t_img:  # interleaved as a recorder writes them
                w.add_imu(int(t[i]), imu.gyro[i], imu.accel[i])
                i += 1
            w.add_image("cam0", t_img, img)
        for j in range(i, n_imu):
            w.add_imu(int(t[j]), imu.gyro[j], imu.accel[j])
    return time.perf_counter() - t0


def write_euroc(path: Path, n_imu: int, n_img: int) -> float | None:
    try:
        from tagvio.io.euroc_writer import EurocWriter
    except ImportError:
        return None
    rng = np.random.default_rng(1)
    t = T0 + np.arange(n_imu, dtype=np.int64) * 5_000_000
    from tagvio.geometry.camera import PinholeCamera
    from tagvio.io.calibration import CameraCalibration, ImuCalibration, SensorRig

    rig = SensorRig(
        ImuCalibration(1.7e-4, 1.9e-5, 2.0e-3, 3.0e-3),
        (CameraCalibration("cam0", PinholeCamera(W, H, 458.0, 457.0, 367.0, 248.0), np.eye(4)),),
    )
    t0 = time.perf_counter()
    with EurocWriter(path) as w:
        w.write_rig(rig)
        w.write_imu(ImuData(t, rng.normal(size=(n_imu, 3)), rng.normal(size=(n_imu, 3))))
        for k, img in enumerate(_images(n_img)):
            w.add_image("cam0", T0 + k * 50_000_000, img)
    return time.perf_counter() - t0


def size_mb(path: Path) -> float:
    files = [f for f in path.rglob("*") if f.is_file()] if path.is_dir() else [path]
    return sum(f.stat().st_size for f in files) / 1e6


def measure_reads(src: object, t_open: float, n_imu: int, n_img: int) -> dict[str, float]:
    """IMU rate counts the opening too (an EuRoC folder parses its CSVs when opened)."""
    t0 = time.perf_counter()
    imu = src.imu()  # type: ignore[attr-defined]
    t_imu = time.perf_counter() - t0 + t_open
    assert len(imu) == n_imu, (len(imu), n_imu)
    t0 = time.perf_counter()
    n = sum(1 for _ in src.stream(imu=True))  # type: ignore[attr-defined]
    t_stream = time.perf_counter() - t0
    assert n == n_imu + n_img, (n, n_imu + n_img)
    t0 = time.perf_counter()
    k = 0
    for rec in src.stream(imu=False):  # type: ignore[attr-defined]
        if isinstance(rec, ImageMessage):
            rec.image()
            k += 1
    t_dec = time.perf_counter() - t0
    assert k == n_img
    return {
        "imu_msgs_per_s": n_imu / t_imu,
        "stream_msgs_per_s": n / t_stream,
        "images_decoded_per_s": n_img / t_dec,
    }


def _rss_mb() -> float:
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
    return float("nan")


def stream_child(path: str, n_img: int) -> None:
    """Child process: stream the bag, decode every image, report RSS samples and peaks as JSON."""
    rss0 = _rss_mb()
    tracemalloc.start()
    src = BagSource(path)
    samples: list[tuple[int, float]] = []
    n = k = 0
    checksum = 0
    t0 = time.perf_counter()
    for rec in src.stream():
        n += 1
        if isinstance(rec, ImageMessage):
            checksum += int(rec.image()[0, 0])
            k += 1
        if n % 500 == 0:
            samples.append((n, _rss_mb()))
    dt = time.perf_counter() - t0
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    samples.append((n, _rss_mb()))
    assert k == n_img, (k, n_img)
    print(
        json.dumps(
            {
                "records": n,
                "images": k,
                "seconds": dt,
                "rss_before_mb": rss0,
                "rss_samples_mb": samples,
                "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
                "tracemalloc_peak_mb": peak / 1e6,
                "checksum": checksum,
            }
        )
    )


def memory_run(tmp: Path, fmt: str, n_img: int) -> dict[str, object]:
    path = tmp / ("mem.bag" if fmt == "rosbag1" else f"mem_{fmt}")
    n_imu = n_img * 10  # 200 Hz IMU with 20 Hz images
    t_write = write_bag(path, fmt, n_imu, n_img)
    mb = size_mb(path)
    out = subprocess.run(
        [sys.executable, __file__, "--_stream", str(path), str(n_img)],
        check=True,
        capture_output=True,
        text=True,
    )
    res: dict[str, object] = json.loads(out.stdout)
    rss = [r for _, r in res["rss_samples_mb"]]  # type: ignore[union-attr]
    res.update(
        {
            "format": fmt,
            "bag_mb": mb,
            "write_s": t_write,
            "imu_samples": n_imu,
            "rss_first_sample_mb": rss[0],
            "rss_last_sample_mb": rss[-1],
            "rss_max_sample_mb": max(rss),
            "rss_growth_mb": rss[-1] - rss[0],
        }
    )
    res.pop("rss_samples_mb")
    res["rss_samples_mb_every_5000"] = [r for i, r in enumerate(rss) if i % 10 == 0]
    shutil.rmtree(path) if path.is_dir() else path.unlink()
    shutil.rmtree(path.with_name(path.name + ".calibration"), ignore_errors=True)
    return res


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="small sizes")
    ap.add_argument(
        "--memory-formats",
        default="rosbag1,rosbag2,mcap",
        help="formats of the big-bag memory run (comma-separated; '' to skip)",
    )
    ap.add_argument("--out", default=str(Path(__file__).parent / "results" / "io_bench.json"))
    ap.add_argument("--_stream", nargs=2, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args._stream:
        stream_child(args._stream[0], int(args._stream[1]))
        return 0
    n_imu, n_img, n_mem = (2_000, 100, 500) if args.quick else (20_000, 1_000, 10_000)
    results: dict[str, object] = {
        "quick": args.quick,
        "python": platform.python_version(),
        "machine": platform.machine(),
        "image": f"{W}x{H} mono8",
        "n_imu": n_imu,
        "n_images": n_img,
        "reads": {},
        "memory": [],
    }
    rows = []
    with tempfile.TemporaryDirectory(prefix="tagvio_io_bench_") as d:
        tmp = Path(d)
        for fmt in ("rosbag1", "rosbag2", "mcap", "euroc"):
            path = tmp / {"rosbag1": "b.bag", "rosbag2": "b_sqlite", "mcap": "b_mcap", "euroc": "euroc"}[fmt]
            if fmt == "euroc":
                t_write = write_euroc(path, n_imu, n_img)
                if t_write is None:
                    continue
                from tagvio.io.euroc import EurocDataset

                t0 = time.perf_counter()
                src: object = EurocDataset.open(path)
            else:
                t_write = write_bag(path, fmt, n_imu, n_img)
                t0 = time.perf_counter()
                src = BagSource(path)
            t_open = time.perf_counter() - t0
            r = measure_reads(src, t_open, n_imu, n_img)
            r.update({"write_s": t_write, "open_s": t_open, "size_mb": size_mb(path)})
            results["reads"][fmt] = r  # type: ignore[index]
            rows.append((fmt, r))
        print(f"reads: {n_imu} IMU samples + {n_img} images {W}x{H} mono8 (one camera)")
        print("IMU msg/s: open + imu() (all samples as arrays); stream msg/s: stream() of IMU + images "
              "without decoding; img decoded/s: stream() of the images, each decoded")
        print(
            f"{'format':<8} {'size MB':>8} {'write s':>8} {'open s':>7} {'IMU msg/s':>11} "
            f"{'stream msg/s':>13} {'img decoded/s':>14}"
        )
        for fmt, r in rows:
            print(
                f"{fmt:<8} {r['size_mb']:>8.1f} {r['write_s']:>8.2f} {r['open_s']:>7.3f} "
                f"{r['imu_msgs_per_s']:>11.0f} {r['stream_msgs_per_s']:>13.0f} "
                f"{r['images_decoded_per_s']:>14.0f}"
            )
        fmts = [f for f in args.memory_formats.split(",") if f]
        if fmts:
            print(
                f"\nmemory: streaming {n_mem} images + {n_mem * 10} IMU samples, decoding every image "
                "(child process)"
            )
            print(
                f"{'format':<8} {'bag MB':>8} {'s':>6} {'RSS first':>10} {'RSS last':>9} {'RSS max':>8} "
                f"{'peak RSS':>9} {'tracemalloc peak':>17}"
            )
        for fmt in fmts:
            m = memory_run(tmp, fmt, n_mem)
            results["memory"].append(m)  # type: ignore[union-attr]
            print(
                f"{fmt:<8} {m['bag_mb']:>8.0f} {m['seconds']:>6.1f} {m['rss_first_sample_mb']:>9.1f}M "
                f"{m['rss_last_sample_mb']:>8.1f}M {m['rss_max_sample_mb']:>7.1f}M {m['peak_rss_mb']:>8.1f}M "
                f"{m['tracemalloc_peak_mb']:>16.1f}M"
            )
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(results, indent=2) + "\n")
    print(f"\nwrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

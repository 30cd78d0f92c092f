"""``tagvio run`` on inputs from which nothing can be estimated: status ``failed`` with the reason
(from the counts), the printed line and exit code 3; the full batch says when it did not iterate."""

from __future__ import annotations

import json
import re
import shutil
from pathlib import Path

import pytest

from tagvio.cli.main import main
from tagvio.cli.run import EXIT_NO_STATE, EXIT_NOT_CONVERGED


@pytest.fixture(scope="module")
def sim2(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """2 s of the default scenario: IMU, ground truth, tag map and the simulator's detections."""
    from tagvio.sim.scenario import load_scenario
    from tagvio.sim.writer import simulate

    out = tmp_path_factory.mktemp("sim") / "default2"
    simulate(load_scenario("default"), out, duration_s=2.0, seed=4, render=False)
    return out


def _unseen_tag_map(data: Path) -> None:
    """The dataset's tag map with ids none of which the recording sees: its tag36h11 tags moved by
    300 ids (valid ids of that family), the others (tag25h9: 35 ids) left out."""
    lines = (data / "tags.yaml").read_text().splitlines(keepends=True)
    keep = [re.sub(r"id: (\d+)", lambda m: f"id: {int(m.group(1)) + 300}", ln) for ln in lines
            if "family:" not in ln or "family: tag36h11" in ln]
    (data / "tags.yaml").write_text("".join(keep))


def _copy(src: Path, dst: Path) -> Path:
    shutil.copytree(src, dst)
    return dst


def _header_only(path: Path) -> None:
    path.write_text(path.read_text().splitlines()[0] + "\n")


def _run_no_state(data: Path, out: Path, capsys: pytest.CaptureFixture[str], *extra: str) -> dict:
    code = main(["run", str(data), "--out", str(out), *extra])
    err = capsys.readouterr().err
    s = json.loads((out / "summary.json").read_text())
    assert code == EXIT_NO_STATE == 3
    assert s["status"] == "failed" and s["error"] is None and s["states"] == 0
    assert err == f"tagvio run: failed: {s['reason']} (exit code 3)\n"  # one line, no raw warning
    return s


def test_header_only_detections_file(sim2: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    data = _copy(sim2, tmp_path / "ds")
    _header_only(data / "mav0" / "cam0" / "tag_detections.csv")
    s = _run_no_state(data, tmp_path / "out", capsys)
    assert s["frames"] == 0
    assert s["reason"] == ("no state estimated: the input holds no camera frame for cam0 (2.00 s of other "
                           "records read): check the camera files (data.csv, tag_detections.csv) or --topics")


NO_IMU = ("no state estimated: no IMU sample reached the estimator in 41 frames (an empty IMU file, a bag "
          "without its IMU topic, IMU samples all later than the images): check the IMU data or --topics "
          "imu=..., or run without it (estimator.use_imu: false) (counts: "
          "frames_waiting_for_initialization 41)")


def test_empty_imu_file(sim2: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    data = _copy(sim2, tmp_path / "ds")
    _header_only(data / "mav0" / "imu0" / "data.csv")
    s = _run_no_state(data, tmp_path / "out", capsys)
    assert s["reason"] == NO_IMU and s["imu_samples"] == 0


def test_imu_samples_all_later_than_the_images(sim2: Path, tmp_path: Path,
                                               capsys: pytest.CaptureFixture[str]) -> None:
    data = _copy(sim2, tmp_path / "ds")
    imu = data / "mav0" / "imu0" / "data.csv"
    lines = imu.read_text().splitlines()
    shifted = [f"{int(t) + 10_000_000_000},{rest}" for t, rest in (ln.split(",", 1) for ln in lines[1:])]
    imu.write_text("\n".join([lines[0], *shifted]) + "\n")
    s = _run_no_state(data, tmp_path / "out", capsys)
    assert s["reason"] == NO_IMU


def test_a_bag_without_its_imu_topic(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from rosbags.rosbag1 import Reader, Writer

    from tagvio.sim.scenario import load_scenario
    from tagvio.sim.writer import simulate

    full = tmp_path / "full.bag"
    simulate(load_scenario("default"), full, fmt="rosbag1", duration_s=2.0, seed=4, render=False)
    bag = tmp_path / "noimu.bag"
    with Reader(full) as r, Writer(bag) as w:  # the same bag without /imu0
        conns = {c.id: w.add_connection(c.topic, c.msgtype, msgdef=c.msgdef.data, md5sum=c.digest)
                 for c in r.connections if c.topic != "/imu0"}
        for c, t, raw in r.messages():
            if c.id in conns:
                w.write(conns[c.id], t, raw)
    calib = tmp_path / "noimu.bag.calibration"  # the IMU calibration stays, its topic is auto-detected
    shutil.copytree(tmp_path / "full.bag.calibration", calib)
    (calib / "topics.yaml").unlink()
    s = _run_no_state(bag, tmp_path / "out", capsys)
    assert s["reason"] == NO_IMU


def test_a_tag_map_without_tags(sim2: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    data = _copy(sim2, tmp_path / "ds")
    (data / "tags.yaml").write_text("tags: []\n")
    s = _run_no_state(data, tmp_path / "out", capsys)
    assert re.fullmatch(r"no state estimated: in 41 frames; the estimator's last status: initializing: "
                        r"no tag detection usable for PnP .*\(counts: frames_waiting_for_initialization 41, "
                        r"init_no_pose 41\)", s["reason"])


def test_a_tag_map_none_of_whose_tags_is_seen(sim2: Path, tmp_path: Path,
                                              capsys: pytest.CaptureFixture[str]) -> None:
    data = _copy(sim2, tmp_path / "ds")
    _unseen_tag_map(data)
    s = _run_no_state(data, tmp_path / "out", capsys)
    assert re.fullmatch(r"no state estimated: in 41 frames; the estimator's last status: initializing: "
                        r"none of the \d+ tags seen .* is in the tag map .*", s["reason"])


def test_unreadable_images(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from tagvio.sim.scenario import load_scenario
    from tagvio.sim.writer import simulate

    data = tmp_path / "ds"
    simulate(load_scenario("default"), data, duration_s=0.5, seed=1, render=True, detections=False)
    for png in (data / "mav0" / "cam0" / "data").glob("*.png"):
        png.write_bytes(b"not a png")
    s = _run_no_state(data, tmp_path / "out", capsys)
    assert s["reason"] == ("no state estimated: none of the images of the 11 frames could be read "
                           "(images_unreadable 11; the notes name the first files) (counts: "
                           "frames_waiting_for_initialization 11, images_unreadable 11)")


def test_a_full_batch_that_never_initializes(sim2: Path, tmp_path: Path,
                                             capsys: pytest.CaptureFixture[str]) -> None:
    data = _copy(sim2, tmp_path / "ds")
    _unseen_tag_map(data)
    s = _run_no_state(data, tmp_path / "out", capsys, "--full-batch")
    assert s["reason"] == ("no state estimated: in 41 frames; the estimator's last status: the estimator "
                           "the full batch starts from never initialized (counts: "
                           "frames_waiting_for_initialization 41, init_no_pose 41)")


def test_a_full_batch_stopped_before_convergence_says_so(sim2: Path, tmp_path: Path,
                                                        capsys: pytest.CaptureFixture[str]) -> None:
    config = tmp_path / "run.yaml"
    # one iteration per stage; without the retroactive start (its joint solution of the first frames
    # leaves the batch, on these 2 s, converged after its first step); corner noise understated (0.1
    # px for the simulator's 0.3 px), so that the first stage's Huber optimum is far from the
    # second's least-squares one: the second stage, whose result the batch is, does not converge in
    # one iteration either
    config.write_text("estimator:\n  batch_max_iterations: 1\n  prestart_buffer_s: 0\n"
                      "  pixel_sigma_px: 0.1\n")
    out = tmp_path / "out"
    code = main(["run", str(sim2), "--out", str(out), "--full-batch", "--config", str(config)])
    captured = capsys.readouterr()
    s = json.loads((out / "summary.json").read_text())
    assert code == EXIT_NOT_CONVERGED == 4
    assert s["status"] == "not_converged" and s["states"] > 30
    b = s["batch"]
    assert b["iterations"] == 1 and b["converged"] is False and b["stop_reason"] == "max_iterations"
    assert b["final_error"] < b["initial_error"]
    assert s["reason"] == (f"full batch not converged: batch_max_iterations reached before convergence "
                           f"(iterations 1, cost {b['initial_error']:.6g} -> {b['final_error']:.6g})")
    assert f"tagvio run: not_converged: {s['reason']} (exit code 4)" in captured.err
    assert (f"full batch: 1 iterations, cost {b['initial_error']:.6g} -> {b['final_error']:.6g}, "
            "not converged (batch_max_iterations reached before convergence)") in captured.out
    assert b["stage1_iterations"] == 1 and b["stage1_stop_reason"] == "max_iterations"
    assert s["estimator_counts"]["batch_detections_rejected"] == 0
    rms1 = b["stage1_reprojection_rms_px"]
    assert (f"full batch first (robust) stage: 1 iterations, corner RMS {rms1:.3f} px; 0 detections "
            "beyond estimator.batch_outlier_px left out") in captured.out


def test_a_bad_dataset_tag_map_names_the_option_that_replaces_it(sim2: Path, tmp_path: Path,
                                                                 capsys: pytest.CaptureFixture[str]) -> None:
    data = _copy(sim2, tmp_path / "ds")
    text = (data / "tags.yaml").read_text()
    (data / "tags.yaml").write_text(text.replace("size: 0.2,", "size: -0.2,", 1))
    assert main(["run", str(data), "--out", str(tmp_path / "out")]) == 1
    err = capsys.readouterr().err
    assert err == (f"tagvio run: error: {data / 'tags.yaml'}: field tags[0].size must be > 0, got -0.2 "
                   "(tagvio run: --tag-map tags.yaml replaces the dataset's tag map)\n")

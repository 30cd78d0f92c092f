"""The checks of :class:`~tagvio.estimator.config.EstimatorConfig`: every field's type and range
(the ranges its :func:`~tagvio.schema.setting` declares, tests/estimator/test_config.py checks they
agree), lists and numbers normalized in place (the dataclass is frozen: ``object.__setattr__``).

Raises :class:`~tagvio.errors.ConfigError` naming the key (``estimator.<name>``) and the value.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

from tagvio.errors import ConfigError
from tagvio.estimator.boards import normalize_tag_boards

__all__ = ["CORNER_FACTORS", "ODOMETRY_NOISE", "OPTIMIZERS", "RETIRED_VO_POLICIES", "check_estimator_config"]

OPTIMIZERS = ("gauss-newton", "levenberg-marquardt")  # estimator.window.Window.optimize
CORNER_FACTORS = ("fused", "builtin")  # estimator.corner_builtin.make_corner_factors
ODOMETRY_NOISE = ("fixed", "adaptive")  # estimator.odometry.OdometryLinks
# landmark marginalization policies that lost on every rendered scenario (docs/vo.md, "Retired")
RETIRED_VO_POLICIES = {
    "keep": "its dense prior over the landmarks was worse than 'condition' on every rendered scenario "
            "(tags-sparse ATE 22.4 vs 11.7 mm) and 8x slower than 'marginalize'",
    "drop": "it lost the leaving state's information and was the worst on every scenario "
            "(no-tags final error 339 vs 10.8 mm for 'marginalize')",
}


def check_estimator_config(cfg: Any) -> None:
    """Check (and normalize) ``cfg``, an ``EstimatorConfig`` being constructed."""
    if not isinstance(cfg.batch_size, int) or not 2 <= cfg.batch_size <= 50:
        raise ConfigError(f"estimator.batch_size must be an integer in 2..50, got {cfg.batch_size!r}")
    for name in ("max_iterations", "batch_max_iterations", "init_align_frames", "non_keyframe_lag"):
        v = getattr(cfg, name)
        if not isinstance(v, int) or isinstance(v, bool) or v < 1:
            raise ConfigError(f"estimator.{name} must be a positive integer, got {v!r}")
    if cfg.init_align_frames < 3:
        raise ConfigError(f"estimator.init_align_frames must be >= 3, got {cfg.init_align_frames}")
    positive = (
        "pixel_sigma_px",
        "huber_k",
        "model_tol",
        "extrinsic_prior_sigma_rot_rad",
        "extrinsic_prior_sigma_pos_m",
        "bias_prior_sigma_gyro",
        "bias_prior_sigma_accel",
        "max_imu_gap_s",
        "integration_sigma",
        "motion_sigma_rot",
        "motion_sigma_pos",
        "odometry_sigma_rot_rad",
        "odometry_sigma_pos_m",
        "odometry_accel_min_mps2",
        "odometry_accel_max_mps2",
        "odometry_angular_accel_min_radps2",
        "odometry_angular_accel_max_radps2",
        "init_still_gyro_std",
        "init_still_accel_std",
        "init_still_window_s",
        "init_max_reproj_px",
        "init_vi_window_s",
        "zupt_max_flow_px",
        "zupt_max_speed",
        "zupt_velocity_sigma",
        "prior_sigma_rot_rad",
        "prior_sigma_pos_m",
        "prior_sigma_vel",
        "static_settle_s",
        "extrinsic_settle_s",
        "divergence_reproj_px",
        "vo_pixel_sigma_px",
        "vo_huber_k",
        "vo_chi2_gate",
        "vo_gate_sigma_px",
        "vo_min_parallax_deg",
        "vo_landmark_prior_sigma_m",
        "vo_conditioned_sigma_px",
        "time_offset_sigma_s",
        "intrinsics_prior_sigma_px",
        "intrinsics_prior_sigma_dist",
    )
    for name in positive:
        v = getattr(cfg, name)
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v <= 0:
            raise ConfigError(f"estimator.{name} must be a positive number, got {v!r}")
        object.__setattr__(cfg, name, float(v))
    if (
        isinstance(cfg.min_tag_side_px, bool)
        or not isinstance(cfg.min_tag_side_px, (int, float))
        or not cfg.min_tag_side_px >= 0
    ):
        raise ConfigError(f"estimator.min_tag_side_px must be >= 0, got {cfg.min_tag_side_px!r}")
    v = cfg.vo_condition_refresh
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v < 0:
        raise ConfigError(f"estimator.vo_condition_refresh must be a number >= 0, got {v!r}")
    object.__setattr__(cfg, "vo_condition_refresh", float(v))
    v = cfg.prestart_buffer_s
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v < 0:
        raise ConfigError(f"estimator.prestart_buffer_s must be a number of seconds >= 0, got {v!r}")
    object.__setattr__(cfg, "prestart_buffer_s", float(v))
    for name in ("estimate_extrinsics", "extrinsics_unknown", "estimate_intrinsics"):
        ext = getattr(cfg, name)
        if isinstance(ext, str):
            ext = tuple(s.strip() for s in ext.split(",") if s.strip())
        if not isinstance(ext, (tuple, list)) or not all(isinstance(s, str) and s for s in ext):
            raise ConfigError(f"estimator.{name} must be a list of camera names, got {ext!r}")
        object.__setattr__(cfg, name, tuple(ext))
    for name in ("keyframe_interval_s", "vo_keyframe_interval_s", "init_settle_s"):
        v = getattr(cfg, name)
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v < 0:
            raise ConfigError(f"estimator.{name} must be a number >= 0 (s), got {v!r}")
        object.__setattr__(cfg, name, float(v))
    for name in ("batch_huber_k", "batch_outlier_px"):
        v = getattr(cfg, name)
        if v is None:
            continue
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v <= 0:
            raise ConfigError(f"estimator.{name} must be a positive number or null, got {v!r}")
        object.__setattr__(cfg, name, float(v))
    if cfg.tag_size_m is not None:
        v = cfg.tag_size_m
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v <= 0:
            raise ConfigError(f"estimator.tag_size_m must be a positive length (m) or null, got {v!r}")
        object.__setattr__(cfg, "tag_size_m", float(v))
    sizes = cfg.tag_sizes_m
    if not isinstance(sizes, Mapping):
        raise ConfigError(f"estimator.tag_sizes_m must map tag ids to sizes (m), e.g. {{7: 0.1}}, "
                          f"got {sizes!r}")
    clean: dict[int, float] = {}
    for k, v in sizes.items():
        if isinstance(k, bool) or not isinstance(k, int) or k < 0:
            raise ConfigError(f"estimator.tag_sizes_m: key {k!r} must be a tag id (an integer >= 0)")
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v <= 0:
            raise ConfigError(f"estimator.tag_sizes_m: tag {k} must have a positive size (m), got {v!r}")
        clean[int(k)] = float(v)
    object.__setattr__(cfg, "tag_sizes_m", clean)
    object.__setattr__(cfg, "tag_boards", normalize_tag_boards(cfg.tag_boards))
    for name in ("vo_min_views", "vo_max_landmarks"):
        v = getattr(cfg, name)
        if not isinstance(v, int) or isinstance(v, bool) or v < (2 if name == "vo_min_views" else 1):
            raise ConfigError(f"estimator.{name} must be an integer >= "
                              f"{2 if name == 'vo_min_views' else 1}, got {v!r}")
    if cfg.optimizer not in OPTIMIZERS:
        raise ConfigError(
            f"estimator.optimizer must be 'gauss-newton' or 'levenberg-marquardt', got {cfg.optimizer!r}"
        )
    if cfg.odometry_noise not in ODOMETRY_NOISE:
        raise ConfigError(
            f"estimator.odometry_noise must be 'fixed' or 'adaptive', got {cfg.odometry_noise!r}"
        )
    if cfg.vo_marginalization in RETIRED_VO_POLICIES:
        raise ConfigError(
            f"estimator.vo_marginalization {cfg.vo_marginalization!r} was retired: "
            f"{RETIRED_VO_POLICIES[cfg.vo_marginalization]}; use 'condition' (the default) or "
            "'marginalize' (docs/vo.md)"
        )
    if cfg.vo_marginalization not in ("condition", "marginalize"):
        raise ConfigError(
            "estimator.vo_marginalization must be 'condition' or 'marginalize', "
            f"got {cfg.vo_marginalization!r}"
        )
    v = cfg.time_offset_s
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or abs(v) > 1.0:
        raise ConfigError(f"estimator.time_offset_s must be a number in -1..1 (s), got {v!r}")
    object.__setattr__(cfg, "time_offset_s", float(v))
    for name in ("estimate_unknown_tags", "use_imu", "init_without_tags", "estimate_time_offset",
                 "zero_velocity_updates"):
        if not isinstance(getattr(cfg, name), bool):
            raise ConfigError(f"estimator.{name} must be true or false, got {getattr(cfg, name)!r}")
    if cfg.tag_map_gravity_aligned is not None and not isinstance(cfg.tag_map_gravity_aligned, bool):
        raise ConfigError(
            "estimator.tag_map_gravity_aligned must be true, false or null, "
            f"got {cfg.tag_map_gravity_aligned!r}"
        )

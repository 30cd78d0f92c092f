"""Which states must stay in the window for now (start-up and static-parameter settling).

A state leaves the window (is marginalized) only once the prior it leaves behind is linearized at
good values. Two cases hold it back, up to the window's hard bound (:data:`MAX_WINDOW`):

- start-up, with an IMU: for ``init_settle_s`` after the first state nothing leaves (biases and
  gravity take seconds to settle; states marginalized before that carried a prior the run could
  not undo: the first 1.5 s at 2-3 mm against 0.3-0.6 mm for the full batch, docs/estimator.md);
- a state tied by a factor to a static variable younger than its settling time
  (``extrinsic_settle_s`` for extrinsics, ``static_settle_s`` for tags estimated online), so the
  prior is not linearized at the parameter's first guess;
- without an IMU, a state that saw a tag not created yet (``pending``): once the tag is created
  its earlier sightings become factors on the states they were seen from
  (:class:`~tagvio.estimator.measurements.PendingTags`), which must still be in the window. Without
  this a start-up that sees a small known tag beside larger unknown ones keeps, for its first
  second, poses fitted to the known tag alone (TagSLAM's test 16: 0.43 px against 0.08 px later).
"""

from __future__ import annotations

from collections.abc import Callable, Collection, Sequence

from tagvio.estimator.config import EstimatorConfig
from tagvio.estimator.keys import X
from tagvio.estimator.window import Window

MAX_WINDOW = 50  # states: hard bound of the window, also while static parameters settle

__all__ = ["MAX_WINDOW", "Settling"]


class Settling:
    """The settling state of one estimator run (a re-initialization starts a new one)."""

    def __init__(self, config: EstimatorConfig, use_imu: bool) -> None:
        self.config = config
        self.use_imu = use_imu
        self.t_first_ns: int | None = None  # the first state's time (start-up settling)
        self.birth_ns: dict[int, int] = {}  # static variable key -> t_ns of its first use

    def born(self, key: int, t_ns: int) -> None:
        """A static variable entered the window at ``t_ns``."""
        self.birth_ns[key] = t_ns

    def holder(
        self, slots: Sequence[tuple[int, int]], window: Window, extrinsic_keys: Collection[int],
        pending: Collection[int] = (),
    ) -> Callable[[int], bool]:
        """``holds(i)``: whether state ``i`` must stay in the window now (``slots``: the window's
        (index, t_ns), oldest first, read at each call as are the window's factors, which the
        marginalizations between calls change; ``pending``: pose keys of states whose sightings
        wait for their tag, held without an IMU)."""

        def holds(i: int) -> bool:
            if not self.use_imu and X(i) in pending:
                return True
            if self.use_imu and slots:
                if self.t_first_ns is None:
                    self.t_first_ns = slots[0][1]
                if (slots[-1][1] - self.t_first_ns) * 1e-9 < self.config.init_settle_s:
                    return True
            return self._observes_young_statics(i, slots[-1][1], window, extrinsic_keys)

        return holds

    def _observes_young_statics(
        self, i: int, t_new: int, window: Window, extrinsic_keys: Collection[int]
    ) -> bool:
        longest = max(self.config.extrinsic_settle_s, self.config.static_settle_s)
        if not any((t_new - b) * 1e-9 < longest for b in self.birth_ns.values()):
            return False  # every static variable has settled (the common case): no record scan
        xk = X(i)
        for r in window.records:
            if xk not in r.keys:
                continue
            for k in r.keys:
                b = self.birth_ns.get(k)
                if b is None:
                    continue
                cfg = self.config
                settle = cfg.extrinsic_settle_s if k in extrinsic_keys else cfg.static_settle_s
                if (t_new - b) * 1e-9 < settle:
                    return True
        return False

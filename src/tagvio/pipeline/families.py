"""Which tag family a recorded detection has: one rule for bag tag topics and ``tag_detections.csv``.

Recorded detections name their family as the detector wrote it (:mod:`tagvio.io.tagnames`):

1. A family name in any common spelling (``tag36h11``, ``36h11``, ``tf36h11``, ``t36h11``) is that
   family.
2. An empty name or a detector's name (``mit``, ``umich``: TagSLAM's detector wrapper writes the
   detector type, or nothing) does not say the family. It takes the tag map's family where the map
   has exactly one, else the configured ``frontend.families`` where that lists exactly one. A map
   and a configuration that both name one family, but different ones, are an error (the tags the
   detections name could not be the map's).
3. Anything else is an error listing the valid families; so is rule 2 without a unique answer (the
   error names the families the recording's detections name, those of the tag map, and the key to
   set, ``frontend.families``).

Ids beyond a family's code count (``tag36h11`` has 587: ids 0 to 586) cannot come from a real
detector: such detections are dropped and counted (``tag_ids_out_of_range``), as a bad row is.
:class:`FamilyRule` applies the rule and keeps the counts a run reports: detections per family and
how many were of tags in the map, so that a run whose map is never seen can say so
(:func:`unseen_map_note`).
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Iterable, Mapping, Sequence

from tagvio.errors import ConfigError
from tagvio.io.records import TagDetectionsMessage
from tagvio.io.tagmap import TAG_FAMILIES, TAG_FAMILY_CODES, TagMap
from tagvio.io.tagnames import DETECTOR_NAMES

__all__ = ["FamilyRule", "check_families_key", "describe_names", "unseen_map_note"]


def describe_names(names: Mapping[str, int] | Sequence[str]) -> str:
    """Family names as a user reads them: ``'' (empty, 1018 detections), 'mit' (12)``."""
    items = names.items() if isinstance(names, Mapping) else ((n, None) for n in names)
    parts = []
    for name, n in sorted(items, key=lambda kv: kv[0]):
        label = "'' (empty)" if name == "" else repr(name)
        parts.append(label if n is None else f"{label}: {n} detections")
    return ", ".join(parts) if parts else "none"


def check_families_key(families: Sequence[str], origin: str) -> None:
    """``frontend.families`` must name real families (whatever supplies the detections)."""
    bad = [f for f in families if f not in TAG_FAMILIES]
    if bad:
        raise ConfigError(f"{origin}: frontend.families lists {', '.join(repr(f) for f in bad)}, which "
                          f"{'is not a tag family' if len(bad) == 1 else 'are not tag families'}; use "
                          f"families of {', '.join(TAG_FAMILIES)}")


class FamilyRule:
    """The family rule of the module docstring for one run.

    ``tag_map``: the run's tag map (None without one); ``configured``: the run's
    ``frontend.families`` (None when not set); ``origin``: where the configuration came from (for
    messages); ``recorded``: how many detections name each raw name in the recording (as far as it
    was scanned before the run; for messages). ``counts``: detections per resolved family
    (``detections:<family>``), ``tag_ids_out_of_range``, ``map_detections`` (of tags in the map).
    """

    def __init__(self, tag_map: TagMap | None, configured: Sequence[str] | None,
                 origin: str = "run configuration", recorded: Mapping[str, int] | None = None) -> None:
        self.tag_map = tag_map
        self.map_families: tuple[str, ...] = tag_map.families if tag_map is not None else ()
        self.configured = tuple(configured) if configured is not None else None
        self.origin = origin
        self.recorded = dict(recorded or {})
        self.counts: Counter[str] = Counter()
        self._map_keys = {t.key for t in tag_map.tags} if tag_map is not None else set()
        self._resolved: dict[str, str] = {}

    def resolve(self, name: str, where: str = "recorded detections") -> str:
        """The family of detections named ``name`` (normalized); a ConfigError where the rule has
        no answer (see module)."""
        got = self._resolved.get(name)
        if got is not None:
            return got
        if name in TAG_FAMILIES:
            family = name
        elif name in DETECTOR_NAMES:
            family = self._for_detector_name(name, where)
        else:
            raise ConfigError(f"{where}: tag family {name!r} is not a tag family; families: "
                              f"{', '.join(TAG_FAMILIES)} (or a detector's name: empty, mit, umich)")
        self._resolved[name] = family
        return family

    def _for_detector_name(self, name: str, where: str) -> str:
        label = "an empty family name" if name == "" else f"the detector name {name!r} as family"
        in_map = set(self.map_families)
        conf = self.configured
        if len(in_map) == 1 and conf is not None and len(conf) == 1 and conf[0] not in in_map:
            raise ConfigError(
                f"{where}: detections give {label}; the tag map's family is {self.map_families[0]} but "
                f"frontend.families ({self.origin}) is [{conf[0]}]: the detections cannot be of both. "
                "Set frontend.families to the map's family, or give the tag map of these tags")
        if len(in_map) == 1:
            return self.map_families[0]
        if conf is not None and len(conf) == 1:
            return conf[0]
        raise ConfigError(
            f"{where}: detections give {label}, which does not say their tag family, and neither the "
            f"tag map nor frontend.families names exactly one. Families named in the recording: "
            f"{describe_names(self.recorded or {name: 0})}; in the tag map: "
            f"{', '.join(self.map_families) or 'none (no tag map)'}; frontend.families: "
            f"{'not set' if conf is None else '[' + ', '.join(conf) + ']'}. Set frontend.families to the "
            "one family these detections are of, e.g. 'frontend: {families: [tag36h11]}' in the run "
            "configuration (--config)")

    def apply(self, msg: TagDetectionsMessage, where: str) -> TagDetectionsMessage:
        """``msg`` with every detection's family resolved and detections of ids beyond their
        family's code count dropped (counted ``tag_ids_out_of_range``)."""
        dets = []
        changed = False
        for det in msg.detections:
            family = self.resolve(det.family, where)
            if det.tag_id >= TAG_FAMILY_CODES[family]:
                self.counts["tag_ids_out_of_range"] += 1
                changed = True
                continue
            if family != det.family:
                det = type(det)(family, det.tag_id, det.corners)
                changed = True
            dets.append(det)
        return type(msg)(msg.t_ns, msg.camera, tuple(dets)) if changed else msg

    def count(self, messages: Iterable[TagDetectionsMessage]) -> None:
        """Count a frame's detections (resolved or detected in images) per family and of map tags."""
        for msg in messages:
            for det in msg.detections:
                self.counts[f"detections:{det.family}"] += 1
                if (det.family, det.tag_id) in self._map_keys:
                    self.counts["map_detections"] += 1


def unseen_map_note(tag_map: TagMap | None, counts: Mapping[str, int],
                    recorded: Mapping[str, int] | None = None) -> str | None:
    """Why no tag of the map was ever seen, where that is so after a run (None otherwise).
    ``counts``: a run's family counts (:meth:`FamilyRule.count`: ``detections:<family>``,
    ``map_detections``); ``recorded``: the family names as the recording wrote them."""
    if tag_map is None or not len(tag_map) or counts.get("map_detections", 0) > 0:
        return None
    per_family = {k.split(":", 1)[1]: int(v) for k, v in counts.items() if k.startswith("detections:")}
    if not per_family:
        return None
    ids = sorted({t.tag_id for t in tag_map.tags})
    shown = ", ".join(str(i) for i in ids[:12]) + (", ..." if len(ids) > 12 else "")
    written = (f" (the recording names them {describe_names(recorded)})"
               if recorded and set(recorded) != set(per_family) else "")
    return (f"no tag of the tag map was ever seen: the detections were of {describe_names(per_family)}"
            f"{written}; the tag map has {', '.join(tag_map.families)} ids {shown}. Check the map's "
            "family and ids, or set frontend.families to the family of the detections")

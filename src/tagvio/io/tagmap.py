"""Tag maps (``tags.yaml``): tag poses T_m_t and sizes; readers/writers by the io work."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

__all__ = ["TagMap", "TagSpec", "tag_corners"]


def tag_corners(size: float) -> NDArray[np.float64]:
    """The four corners (4, 3) of a tag of edge ``size`` in its own frame, in the conventions' order:
    bottom-left, bottom-right, top-right, top-left."""
    h = 0.5 * size
    return np.array([[-h, -h, 0.0], [h, -h, 0.0], [h, h, 0.0], [-h, h, 0.0]])


@dataclass(frozen=True)
class TagSpec:
    """One tag of a map: family, id, black-square edge length (m), pose T_m_t (4, 4)."""

    family: str
    tag_id: int
    size: float
    T_m_t: NDArray[np.float64]

    @property
    def key(self) -> tuple[str, int]:
        return (self.family, self.tag_id)

    def corners_m(self) -> NDArray[np.float64]:
        """The corners (4, 3) in the map frame."""
        c = tag_corners(self.size)
        return c @ self.T_m_t[:3, :3].T + self.T_m_t[:3, 3]


@dataclass(frozen=True)
class TagMap:
    """A set of tags with known poses in the map frame m."""

    tags: tuple[TagSpec, ...]

    def __len__(self) -> int:
        return len(self.tags)

    def __contains__(self, key: object) -> bool:
        return any(t.key == key for t in self.tags)

    def get(self, family: str, tag_id: int) -> TagSpec | None:
        for t in self.tags:
            if t.family == family and t.tag_id == tag_id:
                return t
        return None

    @property
    def families(self) -> tuple[str, ...]:
        return tuple(sorted({t.family for t in self.tags}))

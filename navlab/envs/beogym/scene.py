"""A BeoGym scene: a campus session's sequence graph with each sector's splat and ground maps.

Layout (written by ``navlab-data data=campus_sectors`` and ``data=beogym_sectors``)::

    <session>/sequence_graph.json        navlab.sequence_graph/1 (navlab.campus.sectors)
    <session>/sectors/0000/maps.json     node files["maps"]: navlab.campus.maps.load_maps
    <session>/sectors/0000/splat.ply     node files["splat"]: INRIA 3DGS .ply, sector frame

A sector's Gaussians and maps are in its own frame; an edge ``a -> b`` carries ``T_a_b`` (maps
sector-b coordinates to sector a's), and :meth:`Scene.transform` chains edges for sectors
further apart. Sectors load lazily and stay cached while they are the focus or adjacent to it:
:meth:`Scene.focus` loads the new sector and starts loading its neighbours on a background
thread, so that the next sector switch finds its sector ready instead of stalling the step.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Callable
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from plyfile import PlyParseError

from navlab.campus.maps import GridMaps, load_maps
from navlab.campus.sectors import SEQUENCE_GRAPH, read_sequence_graph, relative_transform
from navlab.envs.beogym.gaussians import Gaussians, load_ply

# Node files the scene reads, and the command that writes each.
FILES = {"maps": "campus_sectors", "splat": "beogym_sectors"}


@dataclass(frozen=True, eq=False)
class SectorData:
    """A loaded sector: its Gaussians and ground maps, both in the sector's frame."""

    gaussians: Gaussians
    maps: GridMaps


def _done(value: SectorData) -> Future:
    future: Future = Future()
    future.set_result(value)
    return future


class Scene:
    """The sectors of a session, loaded on demand.

    Args:
        path: the session directory holding ``sequence_graph.json``, or that file.
        prefetch: load the focus sector's neighbours on a background thread
            (:meth:`focus`); False loads every sector when first used, on the caller's thread.
        warm: called with each sector's data once loaded, on the loading thread: work a
            renderer would otherwise do on a sector's first frame (e.g. a backend's per-scene
            layout), so that it is done before the switch too.

    Raises:
        ValueError: naming the file and property: an invalid sequence graph
            (:func:`navlab.campus.sectors.read_sequence_graph`: bad fields, an edge to a missing
            node), a node without a ``maps`` or ``splat`` file entry (with the command that
            writes it), or an entry naming a file that does not exist.
    """

    def __init__(
        self,
        path: str | Path,
        *,
        prefetch: bool = True,
        warm: Callable[[SectorData], object] | None = None,
    ) -> None:
        path = Path(path)
        self.graph_path = path / SEQUENCE_GRAPH if path.is_dir() else path
        if not self.graph_path.is_file():
            raise ValueError(f"{self.graph_path}: no sequence graph (scene: a session directory)")
        self.root = self.graph_path.parent
        self.graph = read_sequence_graph(self.graph_path)
        if not self.graph.nodes:
            raise ValueError(f"{self.graph_path}: nodes: the sequence graph has no sector")
        self.prefetch = bool(prefetch)
        self.warm = warm
        self._files = {
            s.index: self._node_files(i, s.files) for i, s in enumerate(self.graph.nodes)
        }
        self._adjacent: dict[int, dict[int, np.ndarray]] = {s.index: {} for s in self.graph.nodes}
        for e in self.graph.edges:
            if e.source != e.target:
                self._adjacent[e.source][e.target] = e.T_source_target
                self._adjacent[e.target][e.source] = relative_transform(
                    e.T_source_target, np.eye(4)
                )
        self._transforms: dict[tuple[int, int], np.ndarray] = {}
        self._sectors: dict[int, Future] = {}
        self._pool: ThreadPoolExecutor | None = None

    def _node_files(self, i: int, files: dict[str, str]) -> dict[str, Path]:
        out = {}
        for key, data in FILES.items():
            where = f"{self.graph_path}: nodes[{i}].files.{key}"
            if key not in files:
                raise ValueError(
                    f"{where}: missing; run `navlab-data data={data} data.session={self.root}`"
                )
            out[key] = self.root / files[key]
            if not out[key].is_file():
                raise ValueError(f"{where}: {out[key]} does not exist")
        return out

    @property
    def ids(self) -> list[int]:
        """The sector ids, ascending."""
        return sorted(self._files)

    def _check(self, index: int) -> int:
        if index not in self._files:
            raise ValueError(f"{self.graph_path}: no sector {index!r}; sectors: {self.ids}")
        return index

    def neighbours(self, index: int) -> tuple[int, ...]:
        """The ids of the sectors an edge joins to ``index``, ascending."""
        return tuple(sorted(self._adjacent[self._check(index)]))

    def transform(self, a: int, b: int) -> np.ndarray:
        """(4, 4) ``T_a_b``: maps sector-b coordinates to sector a's, along the fewest edges.

        Raises:
            ValueError: no chain of edges joins the two sectors.
        """
        key = (self._check(a), self._check(b))
        if key not in self._transforms:
            self._transforms[key] = self._chain(a, b)
        return self._transforms[key].copy()

    def _chain(self, a: int, b: int) -> np.ndarray:
        parent: dict[int, int | None] = {a: None}
        queue = deque([a])
        while queue and b not in parent:
            s = queue.popleft()
            for n in sorted(self._adjacent[s]):
                if n not in parent:
                    parent[n] = s
                    queue.append(n)
        if b not in parent:
            raise ValueError(
                f"{self.graph_path}: edges: no chain of edges joins sectors {a} and {b}"
            )
        T = np.eye(4)
        s = b
        while (p := parent[s]) is not None:
            T = self._adjacent[p][s] @ T
            s = p
        return T

    def _load(self, index: int) -> SectorData:
        i = self.ids.index(index)
        data = {}
        for key, reader in (("maps", load_maps), ("splat", load_ply)):
            path = self._files[index][key]
            try:
                data[key] = reader(path)
            except (OSError, ValueError, PlyParseError) as e:
                where = f"{self.graph_path}: nodes[{i}].files.{key}"
                raise ValueError(f"{where}: cannot load {path}: {e}") from e
        sector = SectorData(gaussians=data["splat"], maps=data["maps"])
        if self.warm is not None:
            self.warm(sector)
        return sector

    def _future(self, index: int, background: bool) -> Future:
        if self._check(index) not in self._sectors:
            if background:
                if self._pool is None:
                    self._pool = ThreadPoolExecutor(1, thread_name_prefix="beogym-prefetch")
                self._sectors[index] = self._pool.submit(self._load, index)
            else:
                self._sectors[index] = _done(self._load(index))
        return self._sectors[index]

    def sector(self, index: int) -> SectorData:
        """Sector ``index``'s data, loading it (or waiting for its prefetch) when needed."""
        return self._future(index, background=False).result()

    def maps(self, index: int) -> GridMaps:
        """Sector ``index``'s ground maps (:meth:`sector`)."""
        return self.sector(index).maps

    def gaussians(self, index: int) -> Gaussians:
        """Sector ``index``'s Gaussians (:meth:`sector`)."""
        return self.sector(index).gaussians

    def is_loaded(self, index: int) -> bool:
        """Whether sector ``index`` is in the cache, loaded (a prefetch still running: False)."""
        future = self._sectors.get(self._check(index))
        return future is not None and future.done() and future.exception() is None

    def cached(self) -> list[int]:
        """The sector ids in the cache, loaded or loading, ascending."""
        return sorted(self._sectors)

    def focus(self, index: int) -> SectorData:
        """Makes ``index`` the current sector: loads it, prefetches its neighbours (with
        ``prefetch``), and drops every sector but these from the cache.

        Returns:
            Sector ``index``'s data.
        """
        keep = {index, *self.neighbours(index)}
        for s in [s for s in self._sectors if s not in keep]:
            del self._sectors[s]
        data = self.sector(index)
        if self.prefetch:
            for n in self.neighbours(index):
                self._future(n, background=True)
        return data

    def close(self) -> None:
        """Stops the prefetch thread (after its current load) and empties the cache."""
        if self._pool is not None:
            self._pool.shutdown(wait=True, cancel_futures=True)
            self._pool = None
        self._sectors.clear()

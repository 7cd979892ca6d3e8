"""Finding episodes on disk: a released in-vivo episode folder, a released ex-vivo corpus folder (its
`MCU/` loggers), a lapdrake MCAP recording, or a tree of them (e.g. in vivo `batch_<n>/<ts>/`)."""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Callable

from lapdrake.corpus.episode import CorpusError, Episode
from lapdrake.corpus.exvivo import ExvivoCorpus, is_exvivo_corpus
from lapdrake.corpus.invivo import is_invivo_episode, read_invivo_episode
from lapdrake.corpus.mcap_episode import is_mcap_recording, read_mcap_episode


@dataclasses.dataclass(frozen=True)
class EpisodeSource:
    """An episode that can be loaded; `load` raises CorpusError with the reason when it cannot."""

    name: str
    path: Path
    load: Callable[[], Episode]


def episode_sources(path: str | Path, _prefix: str | None = None, _walk: tuple | None = None
                    ) -> list[EpisodeSource]:
    """Every episode under `path`, in sorted (recording) order.

    Names are paths relative to `path` (`corpus/<yyyymmdd_hhmmss>` for an ex-vivo episode; the folder's own name when
    `path` is itself an episode or session; a recording's file name without `.mcap`). A folder reached
    twice (through a symlink loop, or a link to a folder already listed) is listed once.
    """
    path = Path(path)
    if is_mcap_recording(path):
        return [EpisodeSource(_prefix or path.stem, path, lambda: read_mcap_episode(path))]
    if not path.is_dir():
        raise CorpusError(f"{path} is neither a folder nor an MCAP recording")
    prefix = path.name if _prefix is None else _prefix
    if is_exvivo_corpus(path):
        corpus = ExvivoCorpus(path)
        return [EpisodeSource(f"{prefix}/{name}", path, lambda name=name: corpus.episode(name))
                for name in corpus.episode_names]
    if is_invivo_episode(path):
        return [EpisodeSource(prefix, path, lambda: read_invivo_episode(path))]
    sources = []
    root, visited = _walk if _walk is not None else (path.resolve(), set())
    for child in sorted(p for p in path.iterdir() if p.is_dir() or is_mcap_recording(p)):
        if child.is_dir():
            real = child.resolve()
            # A link into the tree is listed where its target lies; a loop or a second link is not followed.
            if real in visited or (child.is_symlink() and real.is_relative_to(root)):
                continue
            visited.add(real)
        name = child.stem if child.is_file() else child.name
        sources += episode_sources(child, name if _prefix is None else f"{_prefix}/{name}", (root, visited))
    return sources


def load_episode(path: str | Path, name: str | None = None) -> Episode:
    """One episode: an in-vivo folder, or episode `name` of an ex-vivo corpus (its first if None)."""
    path = Path(path)
    if is_mcap_recording(path):
        return read_mcap_episode(path)
    if is_exvivo_corpus(path):
        corpus = ExvivoCorpus(path)
        if not corpus.episode_names:
            raise CorpusError(f"{path} holds no episodes under MCU/")
        return corpus.episode(name or corpus.episode_names[0])
    return read_invivo_episode(path)

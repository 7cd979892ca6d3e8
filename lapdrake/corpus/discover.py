"""Finding episodes on disk: a released in-vivo episode folder, a released ex-vivo corpus folder (its
`MCU/` loggers), a lapdrake MCAP recording, or a tree of them (e.g. in vivo `batch_<n>/<ts>/`).

Links are a decision (ReadOptions.follow_links): an episode whose files or folder resolve outside the
path the user gave is listed, and loading it raises CorpusError naming the link unless the links are
followed; `EpisodeSource.links_outside` lists them either way (`lapdrake corpus check` shows them).
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Callable

from lapdrake.corpus.checks import links_outside
from lapdrake.corpus.episode import CorpusError, Episode, ReadOptions
from lapdrake.corpus.exvivo import ExvivoCorpus, is_exvivo_corpus
from lapdrake.corpus.invivo import is_invivo_episode, read_invivo_episode
from lapdrake.corpus.mcap_episode import is_mcap_recording, read_mcap_episode


@dataclasses.dataclass(frozen=True)
class EpisodeSource:
    """An episode that can be loaded; `load` raises CorpusError with the reason when it cannot.

    links_outside: (path, target) of the episode's files and folders that resolve outside the corpus.
    """

    name: str
    path: Path
    load: Callable[[], Episode]
    links_outside: tuple = ()


def _guarded(load, links, options: ReadOptions):
    """`load`, refused while the episode reads files from outside the corpus and links are not followed."""
    def guarded():
        if links and not options.follow_links:
            path, target = links[0]
            more = f" and {len(links) - 1} more" if len(links) > 1 else ""
            raise CorpusError(f"{path} links outside the corpus (to {target}){more}; not read (pass "
                              "--follow-links to read it)")
        return load()
    return guarded


def _invivo_files(folder: Path) -> list[Path]:
    return [folder, *sorted(folder.iterdir())] if folder.is_dir() else [folder]


def _exvivo_files(corpus: ExvivoCorpus, name: str) -> list[Path]:
    root = corpus.folder
    files = [root / "MCU", root / "Blackmagic", root / "labels", *sorted((root / "labels").glob("*.jsonl"))]
    for instrument in sorted((root / "MCU").glob("*")):
        files += [instrument, instrument / f"episode_{name}.h5"]
    files += sorted((root / "Blackmagic").glob(f"episode_hyperdeck_{name}.*"))
    return files


def episode_sources(path: str | Path, options: ReadOptions = ReadOptions(), _prefix: str | None = None,
                    _walk: tuple | None = None) -> list[EpisodeSource]:
    """Every episode under `path`, in sorted (recording) order.

    Names are paths relative to `path` (`corpus/<yyyymmdd_hhmmss>` for an ex-vivo episode; the folder's own name when
    `path` is itself an episode or session; a recording's file name without `.mcap`). A folder reached
    twice (through a symlink loop, or a link to a folder already listed) is listed once.
    """
    path = Path(path)
    root = _walk[0] if _walk is not None else path.absolute()
    if is_mcap_recording(path):
        links = tuple(links_outside(root if root != path.absolute() else path.parent, [path]))
        return [EpisodeSource(_prefix or path.stem, path, _guarded(lambda: read_mcap_episode(path), links, options),
                              links)]
    if not path.is_dir():
        raise CorpusError(f"{path} is neither a folder nor an MCAP recording")
    prefix = path.name if _prefix is None else _prefix
    if is_exvivo_corpus(path):
        corpus = ExvivoCorpus(path, options)
        sources = []
        for name in corpus.episode_names:
            links = tuple(links_outside(root, _exvivo_files(corpus, name)))
            sources.append(EpisodeSource(f"{prefix}/{name}", path,
                                         _guarded(lambda name=name: corpus.episode(name), links, options), links))
        return sources
    if is_invivo_episode(path):
        links = tuple(links_outside(root, _invivo_files(path)))
        return [EpisodeSource(prefix, path, _guarded(lambda: read_invivo_episode(path, options), links, options),
                              links)]
    sources = []
    real_root, visited = (_walk[1], _walk[2]) if _walk is not None else (path.resolve(), set())
    # Hidden entries are not episodes: a writer's `.<name>.<pid>.partial` folder or file is one being written.
    for child in sorted(p for p in path.iterdir() if not p.name.startswith(".") and (p.is_dir() or is_mcap_recording(p))):
        if child.is_dir():
            real = child.resolve()
            # A link into the tree is listed where its target lies; a loop or a second link is not followed.
            if real in visited or (child.is_symlink() and real.is_relative_to(real_root)):
                continue
            visited.add(real)
        name = child.stem if child.is_file() else child.name
        sources += episode_sources(child, options, name if _prefix is None else f"{_prefix}/{name}",
                                   (root, real_root, visited))
    return sources


def load_episode(path: str | Path, name: str | None = None, options: ReadOptions = ReadOptions()) -> Episode:
    """One episode: an in-vivo folder, or episode `name` of an ex-vivo corpus (its first if None)."""
    path = Path(path)
    if is_mcap_recording(path):
        return read_mcap_episode(path)
    if is_exvivo_corpus(path):
        corpus = ExvivoCorpus(path, options)
        if not corpus.episode_names:
            raise CorpusError(f"{path} holds no episodes under MCU/")
        return corpus.episode(name or corpus.episode_names[0])
    return read_invivo_episode(path, options)

"""The checks every reader of a user's files runs before it trusts what it read.

A corpus, a pairs folder or a recording comes from elsewhere: a file may be cut, flipped, written in
other units, linked from outside, or not a file at all. Each reader (corpus.invivo, corpus.exvivo,
corpus.mcap_episode, learning.dataset, lerobot_export, logger.sweep_recording) takes its file through
these functions rather than checking ad hoc, so one file is judged the same way wherever it is read.

Two kinds of answer:

- *refusals* raise CorpusError with one line naming the file (and dataset or key) and what was wrong:
  a file that is not a regular file, an HDF5 dataset that is not numeric, has the wrong shape or claims
  more rows than the file can hold, JSON nested or sized past its bound. The batch reports the episode
  and goes on (one verdict per episode); a single input given on the command line exits 2.
- *problems* are returned as strings for Episode.issues (the quality filter then drops the episode and
  names the reason): times not finite, not increasing or repeated; values outside their plausible
  range (which tells millimetres from metres); an enumeration outside its values; label segments out of
  order or outside the recording.

Bounds are the module's constants; each says why it is what it is.
"""

from __future__ import annotations

import os
import stat
from pathlib import Path

import numpy as np

from lapdrake.corpus.episode import CorpusError

# JSON a corpus carries (labels.json, session.json, one labels line) is a few kB; a labels file of a day
# is under a MB. Past these bounds a file is not what it claims to be.
MAX_JSON_BYTES = 16 * 2**20
MAX_JSON_DEPTH = 32
MAX_JSONL_BYTES = 64 * 2**20
# An HDF5 dataset's claimed size against what the file stores: a compressed dataset may claim more than
# its storage (zeros compress well), but not by more than this ratio once it is large.
MAX_CLAIM_RATIO = 200.0
SMALL_DATASET_BYTES = 64 * 2**20
MAX_DATASET_BYTES = 8 * 2**30
# A time in seconds (host epoch time, a board clock, a simulation's time) beyond this (the year 5138 in
# Unix time) is not a time: the lower-envelope fit and the interpolation would run on garbage.
MAX_TIME_S = 1e11
# A logger's rows may repeat a stamp as often as the quality filter's stuck-clock bound allows.
LOGGER_REPEATS = 0.01
# Plausible insertion depth `dist` of a logger row in mm (a shaft of at most ~450 mm, negative when the
# tip is withdrawn into the trocar).
DIST_MM_RANGE = (-150.0, 600.0)


def describe_kind(path: Path) -> str:
    """What a path is, in words ("a FIFO", "a folder", ...), for a refusal."""
    try:
        mode = os.stat(path).st_mode
    except OSError as e:
        return f"unreadable ({e.strerror or e})"
    for test, name in ((stat.S_ISDIR, "a folder"), (stat.S_ISFIFO, "a FIFO"), (stat.S_ISSOCK, "a socket"),
                       (stat.S_ISCHR, "a character device"), (stat.S_ISBLK, "a block device")):
        if test(mode):
            return name
    return "not a regular file"


def regular_file(path, what: str | None = None) -> Path:
    """`path` when it is a regular file (links followed); else CorpusError. Opening a FIFO or a device
    would block or read without end, so nothing else is ever opened."""
    path = Path(path)
    try:
        mode = os.stat(path).st_mode
    except FileNotFoundError:
        raise CorpusError(f"{what or path}: no such file") from None
    except OSError as e:
        raise CorpusError(f"{what or path}: cannot be read ({e.strerror or e})") from None
    if not stat.S_ISREG(mode):
        raise CorpusError(f"{what or path} is {describe_kind(path)}, not a regular file; not read")
    return path


def is_regular_file(path) -> bool:
    try:
        return stat.S_ISREG(os.stat(path).st_mode)
    except OSError:
        return False


def json_depth(text: str) -> int:
    """The deepest nesting of [ and { in JSON text (outside strings), without parsing it: deep input
    would exhaust Python's recursion in json.loads."""
    depth = deepest = 0
    in_string = escaped = False
    for c in text:
        if in_string:
            if escaped:
                escaped = False
            elif c == "\\":
                escaped = True
            elif c == '"':
                in_string = False
        elif c == '"':
            in_string = True
        elif c in "[{":
            depth += 1
            deepest = max(deepest, depth)
        elif c in "]}":
            depth -= 1
    return deepest


def loads_bounded(text: str, what: str, max_depth: int = MAX_JSON_DEPTH):
    """json.loads with the depth bound; CorpusError naming `what` when the text is not JSON."""
    import json
    if json_depth(text) > max_depth:
        raise CorpusError(f"{what}: JSON nested deeper than {max_depth} levels; not read")
    try:
        return json.loads(text)
    except (ValueError, RecursionError) as e:
        raise CorpusError(f"{what}: not valid JSON ({str(e).splitlines()[0][:120]})") from None


def read_text_bounded(path, max_bytes: int, what: str | None = None) -> str:
    path = regular_file(path, what)
    size = path.stat().st_size
    if size > max_bytes:
        raise CorpusError(f"{what or path}: {size} bytes, more than the {max_bytes} such a file can hold; not read")
    try:
        return path.read_bytes().decode("utf-8")
    except UnicodeDecodeError as e:
        raise CorpusError(f"{what or path}: not UTF-8 text (byte {e.start})") from None
    except OSError as e:
        raise CorpusError(f"{what or path}: cannot be read ({e.strerror or e})") from None


def read_json(path, what: str | None = None, max_bytes: int = MAX_JSON_BYTES, max_depth: int = MAX_JSON_DEPTH):
    """A bounded JSON file (size, depth), from a regular file only; CorpusError naming it otherwise."""
    what = what or str(path)
    return loads_bounded(read_text_bounded(path, max_bytes, what), what, max_depth)


# -- HDF5 -----------------------------------------------------------------------------------------------

def open_h5(path, what: str | None = None):
    """h5py.File of a regular file, read only; a file HDF5 cannot open is a CorpusError naming it."""
    import h5py
    path = regular_file(path, what)
    try:
        return h5py.File(path, "r")
    except OSError as e:
        raise CorpusError(f"unreadable {what or path.name} (truncated or corrupt file?): "
                          f"{str(e).splitlines()[0][:160]}") from None


def claimed_size_problem(dataset, what: str) -> str | None:
    """Why a dataset's claimed size cannot be trusted (None when it can): more bytes than a logger file
    can hold, or far more than the file stores for it (a header that claims 10⁹ rows)."""
    claimed = int(dataset.size) * int(dataset.dtype.itemsize)
    if claimed <= SMALL_DATASET_BYTES:
        return None
    stored = int(dataset.id.get_storage_size())
    if claimed > MAX_DATASET_BYTES or claimed > MAX_CLAIM_RATIO * max(stored, 1):
        return (f"{what} claims {dataset.shape} ({claimed / 2**20:.0f} MiB) but the file stores "
                f"{stored / 2**20:.1f} MiB for it; not read")
    return None


def read_dataset(group, name: str, what: str, *, ndim: int | tuple = 1, columns: int | None = None,
                 kinds: str = "iuf", required: bool = True):
    """One numeric dataset of an HDF5 group, checked against its description before it is read.

    ndim: the allowed number of dimensions (1: (N,), 2: (N, columns)). kinds: numpy dtype kinds allowed
    (i, u integer, f float, b bool). Returns the array, or None when absent and not `required`.
    """
    import h5py
    where = f"{what}{name}"
    if name not in group:
        if required:
            raise CorpusError(f"{where}: missing (truncated recording?)")
        return None
    try:
        dataset = group[name]
    except (KeyError, OSError, ValueError) as e:
        raise CorpusError(f"{where}: unreadable ({str(e).splitlines()[0][:120]})") from None
    if not isinstance(dataset, h5py.Dataset):
        raise CorpusError(f"{where}: a group, expected a dataset")
    if dataset.dtype.kind not in kinds:
        raise CorpusError(f"{where}: dtype {dataset.dtype} is not numeric (expected {_kinds(kinds)})")
    allowed = (ndim,) if isinstance(ndim, int) else tuple(ndim)
    if dataset.ndim not in allowed:
        raise CorpusError(f"{where}: shape {dataset.shape}, expected {_shape_text(allowed, columns)}")
    if columns is not None and dataset.ndim == 2 and dataset.shape[1] < columns:
        raise CorpusError(f"{where}: shape {dataset.shape}, expected {columns} columns")
    problem = claimed_size_problem(dataset, where)
    if problem:
        raise CorpusError(problem)
    try:
        return dataset[()]
    except (OSError, ValueError, RuntimeError, MemoryError) as e:
        raise CorpusError(f"{where}: unreadable data (truncated or corrupt file?): "
                          f"{str(e).splitlines()[0][:120]}") from None


# What each per-packet logger row dataset must look like (CORPORA.md): ndim (1 = (N,), 2 = (N, k)) and
# the least number of columns. The in-vivo and ex-vivo loggers write the same rows (the ex-vivo one
# logs no `pc_recv`).
LOGGER_ROW_SHAPES = {"timestamp": (1, None), "device_ms": (1, None), "dist": (1, None), "grip": (1, None),
                     "raw_quat": (2, 4), "rcm_quat_rel": (2, 4), "rcm_position": (2, 3), "pc_recv": (1, None)}


def read_logger_rows(f, names, what: str) -> dict:
    """name -> array of the per-packet row datasets `names` of a logger file `f` (an open h5py.File that
    `what` names), each checked against LOGGER_ROW_SHAPES by read_dataset before it is read."""
    return {n: read_dataset(f, n, f"{what}:", ndim=LOGGER_ROW_SHAPES[n][0], columns=LOGGER_ROW_SHAPES[n][1])
            for n in names}


def read_datasets(path, names: tuple, group: str = "") -> tuple[dict, list[str]]:
    """Equal-length 1-D numeric datasets `names` of `group` in one small file (camera.h5, energy.h5),
    cut to the shortest (equal_length_prefix: the arrays and the truncation it reports); a missing or
    unreadable file, group or dataset raises CorpusError naming it."""
    path = Path(path)
    what = f"{path.name}:{group}/" if group else path.name
    try:
        with open_h5(path, path.name) as f:
            if group and group not in f:
                raise CorpusError(f"{what}: missing")
            g = f[group] if group else f
            prefix = what if group else f"{path.name}:"
            return equal_length_prefix({n: read_dataset(g, n, prefix) for n in names}, what)
    except CorpusError:
        raise
    except (OSError, KeyError, ValueError) as e:
        raise CorpusError(f"unreadable {path.name} (truncated file?): {e}") from e


def _kinds(kinds: str) -> str:
    return ", ".join({"i": "integer", "u": "unsigned", "f": "float", "b": "bool"}[k] for k in kinds)


def _shape_text(allowed, columns) -> str:
    return " or ".join("(N,)" if n == 1 else f"(N, {columns or 'k'})" for n in allowed)


# -- Problems (strings for Episode.issues) --------------------------------------------------------------

def equal_length_prefix(arrays: dict, what: str) -> tuple[dict, list[str]]:
    """Cuts a dict of per-sample arrays to their shortest length; reports a truncation if they differ."""
    lengths = {k: len(v) for k, v in arrays.items()}
    n = min(lengths.values()) if lengths else 0
    issues = []
    if len(set(lengths.values())) > 1:
        detail = ", ".join(f"{k} {v}" for k, v in lengths.items())
        issues.append(f"truncated: datasets of unequal length in {what} ({detail}); kept the first {n}")
    return {k: v[:n] for k, v in arrays.items()}, issues


def time_problems(t, what: str, max_repeated: float = 0.0) -> list[str]:
    """Times must be finite, increasing and unique: a repeated block or a step back misaligns streams.
    max_repeated: the fraction of stamps that may equal the previous one (a logger's rows tolerate the
    quality filter's stuck-clock bound; frame stamps none)."""
    t = np.asarray(t, float).reshape(-1)
    if len(t) == 0:
        return []
    if not np.all(np.isfinite(t)):
        return [f"NaN in {what} ({int(np.sum(~np.isfinite(t)))} of {len(t)} stamps not finite)"]
    if np.max(np.abs(t)) > MAX_TIME_S:
        return [f"{what} holds {float(np.max(np.abs(t))):.3g}: not a time in seconds (beyond ±{MAX_TIME_S:.0e} s)"]
    steps = np.diff(t)
    problems = []
    if np.any(steps < 0):
        problems.append(f"non-monotonic time: {what} steps back {int(np.sum(steps < 0))} times")
    if len(steps) and np.mean(steps == 0) > max_repeated:
        problems.append(f"non-monotonic time: {what} repeats {int(np.sum(steps == 0))} stamps")
    return problems


def unit_problem(values, what: str, unit: str, lo: float, hi: float, other_unit: str | None = None,
                 factor: float | None = None) -> str | None:
    """Values outside the plausible range [lo, hi] of their unit, or (with `factor`) all within that
    range divided by `factor`, i.e. written in `other_unit`: insertion depths in metres where
    millimetres are expected all lie within ±0.6 where true millimetres would be a shaft that never
    moved off the trocar."""
    v = np.asarray(values, float).reshape(-1)
    v = v[np.isfinite(v)]
    if len(v) == 0:
        return None
    vmin, vmax = float(v.min()), float(v.max())
    if factor and other_unit and np.any(v != 0) and np.max(np.abs(v)) <= max(abs(lo), abs(hi)) / factor:
        return (f"{what} spans {vmin:.4g}…{vmax:.4g}: looks written in {other_unit}, expected {unit} "
                f"(plausible {lo:g}…{hi:g} {unit})")
    if vmin < lo or vmax > hi:
        return f"{what} spans {vmin:.4g}…{vmax:.4g} {unit}, outside the plausible {lo:g}…{hi:g} {unit}"
    return None


def enum_problem(values, allowed, what: str) -> str | None:
    v = np.asarray(values).reshape(-1)
    bad = ~np.isin(v, np.asarray(list(allowed)))
    if np.any(bad):
        seen = sorted({float(x) for x in v[bad]})[:4]
        return f"{what} holds {seen}, outside {sorted(allowed)} ({int(bad.sum())} values)"
    return None


def quaternion_problem(q, what: str, tolerance: float = 0.1) -> str | None:
    """A rotation quaternion's rows must be unit (the IMU's are, to its float precision)."""
    q = np.asarray(q, float)
    norm = np.linalg.norm(q, axis=-1)
    ok = np.isfinite(norm)
    bad = ok & (np.abs(norm - 1.0) > tolerance)
    if np.any(bad):
        return (f"{what}: {int(bad.sum())} of {len(norm)} rows are not unit quaternions "
                f"(norm {float(np.median(norm[bad])):.3g})")
    return None


def logger_row_problems(rows: dict, what: str) -> list[str]:
    """The per-packet rows against their description: host times increasing and unique, depth in mm,
    aperture 0…100, unit quaternions (the in-vivo and ex-vivo loggers' `timestamp`, `device_ms`,
    `dist`, `grip`, `raw_quat` and, in vivo, `pc_recv`)."""
    problems = time_problems(rows["timestamp"], f"{what}:timestamp", LOGGER_REPEATS)
    # The board clock may repeat and step (the quality filter judges it), but it must be a clock.
    problems += [p for p in time_problems(rows["device_ms"] / 1000.0, f"{what}:device_ms / 1000", 1.0)
                 if not p.startswith("non-monotonic")]
    if "pc_recv" in rows:
        problems += [p for p in time_problems(rows["pc_recv"], f"{what}:pc_recv", 1.0)
                     if not p.startswith("non-monotonic")]
    if "dist" in rows:
        problem = unit_problem(rows["dist"], f"{what}:dist", "mm", DIST_MM_RANGE[0], DIST_MM_RANGE[1],
                               "metres", 1000.0)
        problems += [problem] if problem else []
    problem = unit_problem(rows["grip"], f"{what}:grip", "(0 closed … 100 open)", -5.0, 105.0,
                           "a 0…1 fraction", 100.0)
    problems += [problem] if problem else []
    problem = quaternion_problem(rows["raw_quat"][:, :4], f"{what}:raw_quat")
    problems += [problem] if problem else []
    return problems


def number(value, what: str) -> float:
    """A JSON number (not a bool, not a string); CorpusError naming `what` otherwise."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise CorpusError(f"{what} = {value!r} is not a number")
    value = float(value)
    if not np.isfinite(value):
        raise CorpusError(f"{what} = {value!r} is not finite")
    return value


def segment_problems(steps, what: str, n_frames: int | None = None, span_s: tuple | None = None,
                     slack_s: float = 0.5) -> list[str]:
    """Label segments `{step, f0, f1, t0, t1}`: numbers, f0 ≤ f1 and t0 ≤ t1, in order (each starts at
    or after the previous one's start), frames inside the clip and times inside the recording (with
    `slack_s`, one compensation shift)."""
    if not isinstance(steps, list):
        return [f"{what}: steps is {type(steps).__name__}, expected a list"]
    problems, previous = [], -np.inf
    for k, segment in enumerate(steps):
        where = f"{what} segment {k}"
        if not isinstance(segment, dict):
            problems.append(f"{where} is not an object")
            continue
        if not isinstance(segment.get("step"), str):
            problems.append(f"{where} step {segment.get('step')!r} is not a phase name")
            continue
        try:
            t0, t1 = number(segment.get("t0"), f"{where} t0"), number(segment.get("t1"), f"{where} t1")
            f0 = number(segment["f0"], f"{where} f0") if "f0" in segment else None
            f1 = number(segment["f1"], f"{where} f1") if "f1" in segment else None
        except CorpusError as e:
            problems.append(str(e))
            continue
        if t1 < t0:
            problems.append(f"{where} ({segment.get('step')}) ends before it starts (t1 {t1} < t0 {t0})")
        if f0 is not None and f1 is not None and f1 < f0:
            problems.append(f"{where} ({segment.get('step')}) ends before it starts (f1 {f1:g} < f0 {f0:g})")
        if t0 < previous:
            problems.append(f"{where} ({segment.get('step')}) starts before the previous segment: out of order")
        previous = max(previous, t0)
        if n_frames is not None:
            for f in (f0, f1):
                if f is not None and not (0 <= f < n_frames):
                    problems.append(f"{where} frame {f:g} outside the clip's {n_frames} frames")
                    break
        if span_s is not None and (t0 < span_s[0] - slack_s or t1 > span_s[1] + slack_s):
            problems.append(f"{where} ({segment.get('step')}) {t0:.2f}…{t1:.2f} s lies outside the recording "
                            f"{span_s[0]:.2f}…{span_s[1]:.2f} s")
    return problems


# -- Links and outputs ----------------------------------------------------------------------------------

def file_inside(root: Path, path: Path, issues: list, follow_links: bool = False) -> Path | None:
    """`path` if it exists and resolves inside `root` (a corpus's files stay in the corpus); else None,
    with the reason appended to `issues` when it exists but resolves elsewhere (a link out of the
    corpus is not followed unless `follow_links`)."""
    if not path.exists():
        return None
    if not follow_links and not path.resolve().is_relative_to(Path(root).resolve()):
        issues.append(f"{path.name} resolves outside the corpus folder ({path.resolve()}); not used")
        return None
    return path


def links_outside(root, paths) -> list[tuple[Path, Path]]:
    """(path, target) for each of `paths` (or a folder above it, up to `root`) that resolves outside
    `root`: a corpus's files read from elsewhere."""
    root = Path(root)
    real_root = root.resolve()
    out = []
    for path in paths:
        path = Path(path)
        if not (path.exists() or path.is_symlink()):
            continue
        target = path.resolve()
        if not target.is_relative_to(real_root):
            out.append((path, target))
    return out


def output_overlap(out, inputs) -> str | None:
    """Why writing `out` could destroy an input (None when it cannot): it is an input, holds one, or
    lies inside one."""
    if out is None:
        return None
    target = Path(out).resolve()
    for given in inputs:
        if given is None:
            continue
        source = Path(given).resolve()
        if target == source:
            return f"it is the input {given}"
        if source.is_relative_to(target):
            return f"it holds the input {given}"
        if target.is_relative_to(source) and source.is_dir():
            return f"it lies inside the input {given}"
    return None


def refuse_overlap(argument: str, out, inputs) -> None:
    """CorpusError (exit 2) when output `argument` = `out` would write over an input."""
    problem = output_overlap(out, inputs)
    if problem:
        raise CorpusError(f"refusing {argument} {out}: {problem} (an output must never replace its input; "
                          "choose another folder)")


# -- NumPy archives (exported pairs) --------------------------------------------------------------------

def npz_claims_problem(path) -> str | None:
    """Why an .npz cannot be loaded as it claims (None when it can): a member whose .npy header
    declares more bytes than the member holds (numpy would allocate the claimed array first)."""
    import zipfile
    try:
        with zipfile.ZipFile(path) as archive:
            for info in archive.infolist():
                if not info.filename.endswith(".npy"):
                    continue
                with archive.open(info) as member:
                    version = np.lib.format.read_magic(member)
                    read_header = (np.lib.format.read_array_header_1_0 if version == (1, 0)
                                   else np.lib.format.read_array_header_2_0)
                    shape, _, dtype = read_header(member)
                    claimed = int(np.prod(shape, dtype=np.int64)) * int(dtype.itemsize)
                    if dtype.hasobject:
                        return f"{path}: {info.filename} holds Python objects, not arrays"
                    if claimed > info.file_size:
                        return (f"{path}: {info.filename} claims shape {shape} ({claimed} bytes) but holds "
                                f"{info.file_size} bytes; not read")
    except (zipfile.BadZipFile, ValueError, OSError, EOFError):
        return None  # not an archive at all: the loader says what it is
    return None

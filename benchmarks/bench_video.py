"""Endoscope video decode and export throughput at the published clip sizes, old reader vs new.

Two synthetic clips are written (mp4v, a textured pattern moving every frame so that the codec works as
on real video): ex vivo 3840×2160 at 60 fps and in vivo 1920×1080 at 30 fps, a few seconds each. Then,
interleaved over repeats (the order rotates each repeat), each way of reading is timed on each clip:

- decode floor: `grab()` every frame (the codec alone: no conversion, no resize) — what nothing can beat;
- decode all, old / new: every frame → 320×192 RGB (the policy's image);
- export, old / new: what training export needs, one frame per 100 ms action step (ACTION_RATE_HZ = 10:
  every 6th frame at 60 fps, every 3rd at 30 fps) → 320×192 RGB.

"old" is the reader as it was before (copied below as LegacyVideoFrames: `read()` — decode and convert
to BGR — every frame up to the wanted one, then BGR → RGB and resize at full size); "new" is
lapdrake.corpus.video.VideoFrames (`grab()` the frames passed over, `retrieve()` the wanted one, resize
to 320×192 before the colour conversion). Reported per clip and way: median wall and CPU time, frames
delivered per second, × real time (clip seconds per wall second), and new/old ratios; beside them the
machine load (/proc/loadavg) and the CPU steal over the run (/proc/stat). The frames of old and new are
compared too (they are the same pixels).

Only the mp4v encoder ships with opencv-python, so the generated clips are MPEG-4 Part 2; the released clips
are H.264/H.265, whose decode costs more per frame: time one with --clip-file (its own size and rate).

Usage: python benchmarks/bench_video.py [--seconds 3] [--repeats 5] [--threads 1] [--workdir DIR]
                                        [--clip-file CLIP.mp4 ...] [--out benchmarks/results/video_decode.json]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

from lapdrake.contract import ACTION_RATE_HZ, IMAGE_HEIGHT, IMAGE_WIDTH
from lapdrake.corpus.video import VideoFrames, VideoInfo, write_mp4

SIZE = (IMAGE_WIDTH, IMAGE_HEIGHT)
CLIPS = {  # name: (width, height, fps) as published
    "exvivo_4k60": (3840, 2160, 60.0),
    "invivo_1080p30": (1920, 1080, 30.0),
}


class LegacyVideoFrames:
    """lapdrake.corpus.video.VideoFrames before this change (commit 5e5e1db), kept to time against."""

    _SEEK_AHEAD = 30

    def __init__(self, path, size=None):
        self.path = Path(path)
        self.size = size
        self._capture = None
        self._next_index = 0
        self._cached = (-1, None)

    def _open(self):
        if self._capture is None:
            self._capture = cv2.VideoCapture(str(self.path))
            if not self._capture.isOpened():
                raise OSError(f"cannot open video {self.path}")
            self._next_index = 0

    def frame(self, index):
        if index == self._cached[0]:
            return self._cached[1]
        self._open()
        if index < self._next_index or index > self._next_index + self._SEEK_AHEAD:
            self._capture.set(cv2.CAP_PROP_POS_FRAMES, index)
            self._next_index = index
        bgr = None
        while self._next_index <= index:
            ok, bgr = self._capture.read()
            self._next_index += 1
            if not ok:
                return None
        rgb = cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
        if self.size is not None and (rgb.shape[1], rgb.shape[0]) != tuple(self.size):
            rgb = cv2.resize(rgb, tuple(self.size), interpolation=cv2.INTER_AREA)
        self._cached = (index, rgb)
        return rgb

    def close(self):
        if self._capture is not None:
            self._capture.release()
            self._capture = None


def moving_pattern(n, width, height, seed=0):
    """RGB frames: a smooth random texture (features of ~8 px) drifting 3 px right and 2 px down a frame."""
    rng = np.random.default_rng(seed)
    base = cv2.resize(rng.integers(0, 255, (height // 8, width // 8, 3), dtype=np.uint8), (width, height),
                      interpolation=cv2.INTER_CUBIC)
    for i in range(n):
        yield np.roll(base, (2 * i, 3 * i), axis=(0, 1))


def cpu_times():
    """(steal, total) jiffies of all CPUs from /proc/stat, or None off Linux."""
    try:
        fields = [int(x) for x in Path("/proc/stat").read_text().splitlines()[0].split()[1:9]]
    except OSError:
        return None
    return fields[7], sum(fields)


def loadavg():
    try:
        return [float(x) for x in Path("/proc/loadavg").read_text().split()[:3]]
    except OSError:
        return None


def steal_fraction(before, after):
    if before is None or after is None or after[1] <= before[1]:
        return None
    return (after[0] - before[0]) / (after[1] - before[1])


def decode_floor(path, n, stride):
    capture = cv2.VideoCapture(str(path))
    count = 0
    while capture.grab():
        count += 1
    capture.release()
    assert count == n, (count, n)
    return None


def read_old(indices):
    def run(path, n, stride):
        video = LegacyVideoFrames(path, SIZE)
        out = [video.frame(i) for i in indices(n, stride)]
        video.close()
        return out
    return run


def read_new(indices):
    def run(path, n, stride):
        video = VideoFrames(path, SIZE)
        out = list(video.frames(indices(n, stride)))
        video.close()
        return out
    return run


def every_frame(n, stride):
    return range(n)


def export_steps(n, stride):
    return range(0, n, stride)


METHODS = {  # name: (function, which frames it delivers)
    "decode_floor": (decode_floor, every_frame),
    "decode_all_old": (read_old(every_frame), every_frame),
    "decode_all_new": (read_new(every_frame), every_frame),
    "export_old": (read_old(export_steps), export_steps),
    "export_new": (read_new(export_steps), export_steps),
}


def bench_clip(name, path, width, height, fps, n, repeats):
    stride = max(1, int(round(fps / ACTION_RATE_HZ)))
    clip_s = n / fps
    # Same pixels, old and new (also warms the page cache and the codec).
    old = read_old(export_steps)(path, n, stride)
    new = read_new(export_steps)(path, n, stride)
    assert all(f is not None and f.shape == (IMAGE_HEIGHT, IMAGE_WIDTH, 3) for f in new)
    max_diff = max(int(np.abs(a.astype(int) - b).max()) for a, b in zip(old, new))

    wall = {m: [] for m in METHODS}
    cpu = {m: [] for m in METHODS}
    names = list(METHODS)
    load_before, stat_before = loadavg(), cpu_times()
    for r in range(repeats):
        for m in names[r % len(names):] + names[:r % len(names)]:
            fn = METHODS[m][0]
            t0, c0 = time.perf_counter(), time.process_time()
            fn(path, n, stride)
            wall[m].append(time.perf_counter() - t0)
            cpu[m].append(time.process_time() - c0)
    load_after, stat_after = loadavg(), cpu_times()

    results = {}
    for m, (_, which) in METHODS.items():
        delivered = len(which(n, stride))
        w, c = statistics.median(wall[m]), statistics.median(cpu[m])
        results[m] = dict(frames_delivered=delivered, frames_decoded=n if m.startswith("decode") else
                          (len(range(0, n, stride)) - 1) * stride + 1,
                          wall_s_median=w, wall_s_min=min(wall[m]), wall_s_all=wall[m], cpu_s_median=c,
                          fps=delivered / w, fps_cpu=delivered / c, x_real_time=clip_s / w,
                          x_real_time_cpu=clip_s / c)
    ratio = lambda a, b, key="wall_s_median": results[b][key] / results[a][key]  # noqa: E731  speed a over b
    return dict(
        clip=name, width=width, height=height, fps=fps, frames=n, seconds=clip_s, codec="mp4v",
        file_mb=path.stat().st_size / 1e6, bitrate_mbit_s=8 * path.stat().st_size / 1e6 / clip_s,
        export_stride=stride, export_hz=fps / stride, output=[IMAGE_WIDTH, IMAGE_HEIGHT],
        old_vs_new_max_abs_pixel_diff=max_diff, methods=results,
        speedup_new_over_old=dict(decode_all=ratio("decode_all_new", "decode_all_old"),
                                  export=ratio("export_new", "export_old"),
                                  decode_all_cpu=ratio("decode_all_new", "decode_all_old", "cpu_s_median"),
                                  export_cpu=ratio("export_new", "export_old", "cpu_s_median")),
        new_share_of_decode_floor=dict(  # 1.0: as fast as the codec alone on the same frames
            decode_all=results["decode_floor"]["wall_s_median"] / results["decode_all_new"]["wall_s_median"],
            export=results["decode_floor"]["wall_s_median"] * results["export_new"]["frames_decoded"] / n
            / results["export_new"]["wall_s_median"]),
        load=dict(loadavg_before=load_before, loadavg_after=load_after,
                  cpu_steal_fraction=steal_fraction(stat_before, stat_after)))


def fourcc(path):
    capture = cv2.VideoCapture(str(path))
    code = int(capture.get(cv2.CAP_PROP_FOURCC))
    capture.release()
    return "".join(chr((code >> 8 * i) & 0xFF) for i in range(4))


def reusable(path, info):
    """A clip of an earlier run in --workdir with the same size, rate and length."""
    try:
        return path.exists() and VideoFrames(path).check() == info
    except OSError:
        return False


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=3.0, help="length of each test clip")
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--threads", type=int, default=1, help="cv2.setNumThreads (resize, colour); "
                        "0 = OpenCV's default. The codec's own threads are left as OpenCV sets them.")
    parser.add_argument("--clips", nargs="+", choices=list(CLIPS), default=list(CLIPS))
    parser.add_argument("--clip-file", type=Path, nargs="*", default=[],
                        help="also time these mp4s as they are (e.g. a released H.264 clip)")
    parser.add_argument("--workdir", type=Path, help="keep the clips here (default: a temporary folder)")
    parser.add_argument("--out", type=Path, help="write the results as JSON")
    args = parser.parse_args(argv)
    if args.threads > 0:
        cv2.setNumThreads(args.threads)

    with tempfile.TemporaryDirectory() as tmp:
        workdir = args.workdir or Path(tmp)
        workdir.mkdir(parents=True, exist_ok=True)
        stat_start, t_start = cpu_times(), time.time()
        clips = []
        for name in args.clips:
            width, height, fps = CLIPS[name]
            n = int(round(args.seconds * fps))
            path = workdir / f"{name}.mp4"
            t0 = time.perf_counter()
            if not reusable(path, VideoInfo(path, width, height, fps, n)):
                write_mp4(path, moving_pattern(n, width, height), fps)
            write_s = time.perf_counter() - t0
            print(f"{name}: {n} frames {width}×{height} at {fps:g} fps, {path.stat().st_size / 1e6:.1f} MB "
                  f"(written in {write_s:.1f} s); timing {args.repeats} repeats …", flush=True)
            clips.append(bench_clip(name, path, width, height, fps, n, args.repeats))
        for path in args.clip_file:
            info = VideoFrames(path).check()
            print(f"{path}: {info.frame_count} frames {info.width}×{info.height} at {info.fps:g} fps; "
                  f"timing {args.repeats} repeats …", flush=True)
            clip = bench_clip(path.stem, path, info.width, info.height, info.fps, info.frame_count, args.repeats)
            clips.append(clip | dict(codec=fourcc(path), file=str(path)))
        steal_all = steal_fraction(stat_start, cpu_times())

    report = dict(
        benchmark="bench_video", date_utc=time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime(t_start)),
        command="python benchmarks/bench_video.py " + " ".join(argv if argv is not None else sys.argv[1:]),
        repeats=args.repeats, cv2_version=cv2.__version__, cv2_threads=cv2.getNumThreads(),
        cpu_count=os.cpu_count(), machine=platform.machine(), python=platform.python_version(),
        cpu_steal_fraction_whole_run=steal_all, clips=clips)

    for c in clips:
        load = c["load"]
        steal = load["cpu_steal_fraction"]
        print(f"\n{c['clip']}: {c['width']}×{c['height']} {c['fps']:g} fps, {c['seconds']:.1f} s, "
              f"{c['bitrate_mbit_s']:.0f} Mbit/s {c['codec']} → {IMAGE_WIDTH}×{IMAGE_HEIGHT}; export every "
              f"{c['export_stride']} frames ({c['export_hz']:g} Hz); loadavg {load['loadavg_before']} → "
              f"{load['loadavg_after']}, steal {'n/a' if steal is None else f'{100 * steal:.1f} %'}")
        print(f"  {'way':16s} {'frames/s':>9s} {'× real time':>12s} {'wall s':>8s} {'cpu s':>7s}")
        for m, r in c["methods"].items():
            print(f"  {m:16s} {r['fps']:9.1f} {r['x_real_time']:12.2f} {r['wall_s_median']:8.2f} "
                  f"{r['cpu_s_median']:7.2f}")
        s = c["speedup_new_over_old"]
        f = c["new_share_of_decode_floor"]
        print(f"  new/old: decode all {s['decode_all']:.2f}× (cpu {s['decode_all_cpu']:.2f}×), export "
              f"{s['export']:.2f}× (cpu {s['export_cpu']:.2f}×); new at {100 * f['decode_all']:.0f} % / "
              f"{100 * f['export']:.0f} % of the codec-only speed; old vs new pixels max "
              f"|diff| {c['old_vs_new_max_abs_pixel_diff']}")
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(report, indent=2) + "\n")
        print(f"\nwrote {args.out}")


if __name__ == "__main__":
    main()

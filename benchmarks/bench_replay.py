"""Replay throughput on one core: the channel pipeline of an in-vivo episode, and video decode apart.

A synthetic in-vivo episode (10 s, 120 Hz IMU, 100 Hz ToF and Hall per board, 30 fps endoscope) is written
in the released layout, then timed (medians of repeats):

- channel pipeline, offline: read the folder (h5py), quality filters, latency matching + 16-step action
  chunks (lapdrake.corpus.export.export_arrays), np.savez — what `lapdrake replay --export` does per episode;
- channel pipeline, Drake: the replay scenario built by lapdrake.builder.build_diagram (ReplayStation and the
  whole control stack, driver none) simulated through the episode without video (`lapdrake replay --meshcat`);
- video decode: OpenCV decode + resize to 320×192 of the episode's camera.mp4 (written at --video-size).

Usage: python benchmarks/bench_replay.py [--duration 10] [--repeats 5] [--video-size 1280 720]
"""

import argparse
import os
import tempfile
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")

import cv2  # noqa: E402
import numpy as np  # noqa: E402

from lapdrake.contract import IMAGE_HEIGHT, IMAGE_WIDTH  # noqa: E402
from lapdrake.corpus.export import export_arrays, params_for_episode  # noqa: E402
from lapdrake.corpus.invivo import read_invivo_episode, write_invivo_episode  # noqa: E402
from lapdrake.corpus.quality import check_episode  # noqa: E402
from lapdrake.corpus.synthetic import make_episode  # noqa: E402
from lapdrake.corpus.video import VideoFrames  # noqa: E402
from lapdrake.latency import INVIVO  # noqa: E402


def textured_frames(n, width, height, seed=0):
    """Frames with moving texture so the encoder cannot collapse them (decode cost like real video)."""
    rng = np.random.default_rng(seed)
    base = cv2.resize(rng.integers(0, 255, (height // 8, width // 8, 3), dtype=np.uint8), (width, height))
    for i in range(n):
        yield np.roll(base, 4 * i, axis=1)


def times_of(fn, repeats):
    """(median, best) wall time of fn over repeats; best is the uncontended cost on a shared machine."""
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return float(np.median(times)), float(np.min(times))


def drake_replay(folder):
    """The episode through the replay scenario's diagram (lapdrake.builder.build_diagram on the
    ReplayStation: the whole control stack, driver none), as `lapdrake replay` plays it."""
    from lapdrake.replay import replay_episode, replay_scenario

    episode = read_invivo_episode(folder)
    replay_episode(replay_scenario(video=False), episode, latency_table=INVIVO)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=10.0)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--video-size", type=int, nargs=2, default=[1280, 720])
    args = parser.parse_args(argv)
    cv2.setNumThreads(1)
    episode, _ = make_episode("invivo", duration_s=args.duration, seed=0)
    n_frames = len(episode.frame_times_s)
    with tempfile.TemporaryDirectory() as tmp:
        folder = write_invivo_episode(Path(tmp) / "ep", episode,
                                      video_frames=textured_frames(n_frames, *args.video_size))
        out = Path(tmp) / "ep.npz"

        def offline():
            ep = read_invivo_episode(folder)
            assert check_episode(ep).ok
            np.savez(out, **export_arrays(ep, INVIVO, out_dir=out.parent))

        def stages():
            t0 = time.perf_counter()
            ep = read_invivo_episode(folder)
            t1 = time.perf_counter()
            check_episode(ep)
            t2 = time.perf_counter()
            arrays = export_arrays(ep, INVIVO)
            t3 = time.perf_counter()
            np.savez(out, **arrays)
            t4 = time.perf_counter()
            return np.array([t1 - t0, t2 - t1, t3 - t2, t4 - t3])

        offline()  # warm up imports and caches
        total = times_of(offline, args.repeats)
        split_runs = np.array([stages() for _ in range(args.repeats)])
        split = np.median(split_runs, axis=0)
        align_best = split_runs[:, 2].min()
        drake = times_of(lambda: drake_replay(folder), max(1, args.repeats // 2))

        def decode():
            video = VideoFrames(folder / "camera.mp4", (IMAGE_WIDTH, IMAGE_HEIGHT))
            for i in range(n_frames):
                assert video.frame(i) is not None
            video.close()
        decode_s, decode_best = times_of(decode, max(1, args.repeats // 2))

    d = args.duration
    print(f"in-vivo episode: {d:.0f} s, {n_frames} frames, 2 boards × (IMU 120 Hz, ToF 100 Hz, Hall 100 Hz)")
    print("real-time factors: median (best) of repeats; target ≥ 1000× for the channel pipeline")
    print(f"channel pipeline, align + chunks : {d / split[2]:7.0f}× ({d / align_best:.0f}×)   "
          "latency matching + 16-step action labels of both arms")
    print(f"offline export incl. disk I/O    : {d / total[0]:7.0f}× ({d / total[1]:.0f}×)   "
          "read folder + filters + align + chunks + savez")
    print("   medians: read {:.1f} ms, filters {:.1f} ms, align + chunks {:.1f} ms, savez {:.1f} ms".format(
        *(1000 * split)))
    print(f"Drake diagram replay (no video)  : {d / drake[0]:7.0f}× ({d / drake[1]:.0f}×)   "
          "build_diagram on the ReplayStation: the whole control stack, 60 Hz steps")
    print(f"video decode {args.video_size[0]}×{args.video_size[1]} → 320×192: {n_frames / decode_s:5.0f} frames/s "
          f"({n_frames / decode_best:.0f}) = {d / decode_s:.1f}× real time at 30 fps")


if __name__ == "__main__":
    main()

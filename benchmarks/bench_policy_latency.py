"""Policy step latency: observation window -> 16-step chunk (encoder + 8 DDIM U-Net passes).

    /work/venv/bin/python benchmarks/bench_policy_latency.py [--threads 2] [--device cpu] [--json out.json]

Runs the PolicySystem's own step (`PolicyRunner`: resize, encode, condition, DDIM) on random-init models
for the default config (diagrams/policy_default.yaml, small CNN at 160x96) and for the DINOv3 ViT-B/16
encoder at the contract's 320x192. Two cases per encoder:

- cold: both n_obs frames are new (no feature cache), the worst case;
- steady: one new frame per step, the older one cached from the previous step (10 Hz operation).

Reports p50 / p95 in ms. Target: default encoder p95 <= 100 ms on the 2-core CPU.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import pathlib
import sys
import time

import numpy as np
import torch

REPO = pathlib.Path(__file__).resolve().parents[1]


def configs():
    from lapdrake.learning.config import load_config

    default = load_config(REPO / "diagrams" / "policy_default.yaml")
    vit = dataclasses.replace(
        default, encoder=dataclasses.replace(default.encoder, kind="dinov3_vitb16", trainable_blocks=1),
        data=dataclasses.replace(default.data, image_height=192, image_width=320))
    return {"small_cnn (default, 160x96)": default, "dinov3_vitb16 (random init, 320x192)": vit}


def measure(config, iterations: int, warmup: int, device: str, fp16: bool) -> dict:
    from lapdrake.learning.policy import DiffusionPolicy, PolicyRunner

    torch.manual_seed(0)
    policy = DiffusionPolicy(config, load_weights=False)
    runner = PolicyRunner(policy, device=device, fp16_encoder=fp16)
    rng = np.random.default_rng(0)
    frames = [rng.integers(0, 255, (192, 320, 3), dtype=np.uint8) for _ in range(4)]
    history = np.zeros((config.data.n_obs, 8), np.float32)
    results = {}
    for case in ("cold", "steady"):
        times = []
        for k in range(warmup + iterations):
            if case == "cold":
                runner._cache.clear()
            window = [(0.1 * (k + j), frames[(k + j) % 4]) for j in range(config.data.n_obs)]
            if device.startswith("cuda"):
                torch.cuda.synchronize()
            start = time.perf_counter()
            chunk = runner(window, history, 1.0, (0.5, 0.2), seed=k)
            if device.startswith("cuda"):
                torch.cuda.synchronize()
            if k >= warmup:
                times.append(1e3 * (time.perf_counter() - start))
        assert chunk.shape == (16, 11) and np.all(np.isfinite(chunk))
        results[case] = {"p50_ms": float(np.percentile(times, 50)), "p95_ms": float(np.percentile(times, 95)),
                         "n": len(times)}
    results["parameters_M"] = sum(p.numel() for p in policy.parameters()) / 1e6
    return results


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--fp16", action="store_true", help="CUDA: run the encoder in fp16")
    parser.add_argument("--iterations", type=int, default=40, help="timed steps (ViT: a quarter of them)")
    parser.add_argument("--json", default=None)
    args = parser.parse_args(argv)
    torch.set_num_threads(args.threads)
    report = {"threads": args.threads, "device": args.device, "torch": torch.__version__, "results": {}}
    print(f"policy step latency, torch {torch.__version__}, {args.threads} threads, {args.device}"
          f"{' fp16 encoder' if args.fp16 else ''}")
    print(f"{'encoder':40s} {'params':>8s} {'case':>7s} {'p50 ms':>9s} {'p95 ms':>9s}")
    for name, config in configs().items():
        vit = "vit" in name
        iterations = max(4, args.iterations // 4) if vit and args.device == "cpu" else args.iterations
        result = measure(config, iterations, warmup=2 if vit else 5, device=args.device, fp16=args.fp16)
        report["results"][name] = result
        for case in ("cold", "steady"):
            r = result[case]
            print(f"{name:40s} {result['parameters_M']:7.1f}M {case:>7s} {r['p50_ms']:9.1f} {r['p95_ms']:9.1f}")
    default_p95 = report["results"]["small_cnn (default, 160x96)"]["cold"]["p95_ms"]
    print(f"default encoder cold p95 {default_p95:.1f} ms: {'meets' if default_p95 <= 100 else 'MISSES'} "
          "the 100 ms target")
    if args.json:
        pathlib.Path(args.json).write_text(json.dumps(report, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())

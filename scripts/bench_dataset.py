"""Benchmark the Dataset: samples per second in one process and through DataLoader workers.

    python scripts/bench_dataset.py [configs/cornell_box.yaml] [--batch-size 4096]

On the fixture's DRPoints (all observations selected, so the tables are the largest) it times:
the batched fetch in-process (``ds[indices]`` over a shuffled epoch; with torch's default
threads and with one, as each loader worker has), the same batches through
``batch_loader`` with two persistent workers, torch's default ``DataLoader(ds, batch_size=B)``
(``__getitems__`` plus ``default_collate``), and, as the floor, a bare ``index_select`` of the
same number of rows from one packed float tensor. Prints JSON with the medians of
``--repeat`` epochs and the bytes per observation the Dataset holds.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path

import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def rate(fn, samples: int, repeat: int) -> float:
    """Median samples per second of ``repeat`` calls of ``fn`` (each handling ``samples``)."""
    fn()  # warm up (workers start, caches fill)
    times = []
    for _ in range(repeat):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return samples / statistics.median(times)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("config", nargs="?", default=str(ROOT / "configs" / "cornell_box.yaml"))
    parser.add_argument("--batch-size", type=int, default=4096)
    parser.add_argument("--repeat", type=int, default=5)
    parser.add_argument("--epochs", type=int, default=10, help="epochs per timed call")
    args = parser.parse_args()

    from drprep_torch import (
        DRPointBatchSampler,
        DRPointDataset,
        batch_loader,
        load_scene,
        preprocess,
    )

    points = preprocess(load_scene(args.config), progress=False)
    ds = DRPointDataset(points, fraction=1.0)
    n, b = len(ds), args.batch_size
    epoch_samples = n * args.epochs
    sampler = DRPointBatchSampler(ds, b, shuffle=True)

    def in_process():
        for _ in range(args.epochs):
            for indices in sampler:
                ds[indices]

    loader = batch_loader(ds, b, num_workers=2, persistent_workers=True)

    def two_workers():
        for _ in range(args.epochs):
            for _batch in loader:
                pass

    default = torch.utils.data.DataLoader(ds, batch_size=b, shuffle=True)

    def default_collate():
        for _batch in default:
            pass

    table = torch.randn(n, 12)
    batches = list(sampler)

    def bare_gather():
        for _ in range(args.epochs):
            for indices in batches:
                torch.index_select(table, 0, indices)

    threads = torch.get_num_threads()
    in_process_rate = rate(in_process, epoch_samples, args.repeat)
    torch.set_num_threads(1)  # what each loader worker gets
    one_thread_rate = rate(in_process, epoch_samples, args.repeat)
    torch.set_num_threads(threads)
    result = {
        "scene": args.config,
        "observations": points.num_observations,
        "batch_size": b,
        "threads": threads,
        "samples_per_second": {
            "batched_in_process": in_process_rate,
            "batched_in_process_1_thread": one_thread_rate,
            "batch_loader_2_workers": rate(two_workers, epoch_samples, args.repeat),
            "default_dataloader_collate": rate(default_collate, n, max(1, args.repeat // 2)),
            "baseline_bare_index_select": rate(bare_gather, epoch_samples, args.repeat),
        },
        "bytes_per_observation": ds.nbytes() / points.num_observations,
        "targets": {"batched_in_process": 20e6, "batch_loader_2_workers": 5e6, "bytes": 100},
    }
    rates = result["samples_per_second"]
    result["ratio_to_bare_index_select"] = (
        rates["batched_in_process"] / rates["baseline_bare_index_select"]
    )
    print(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()

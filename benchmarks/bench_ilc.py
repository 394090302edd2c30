"""Speed of a Monte Carlo learning study on the model-based hand (a measurement, not a test).

1000 learning runs x 10 iterations (11 trials of 90 samples each, plus the approach to
contact), the paper's design and law (γ = 1, no D), sensor noise 0.05 N, plant gain spread
±30 % across runs, the hand's default realism (1-degree servo steps, slew and range limits,
force reflex, FSR and 10-bit ADC). Target: under 10 s on 2 cores.

Run ``.venv/bin/python benchmarks/bench_ilc.py [--runs 1000] [--repeat 3]``.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from graspilc import studies


def main() -> None:
    """Time :func:`graspilc.studies.study` and print the best of ``--repeat`` runs."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=1000)
    parser.add_argument("--iterations", type=int, default=10)
    parser.add_argument("--repeat", type=int, default=3)
    args = parser.parse_args()
    times = []
    result = None
    for k in range(args.repeat):
        t0 = time.perf_counter()
        result = studies.study(runs=args.runs, iterations=args.iterations, seed=k,
                           noise_std_n=0.05, plant_error=0.3)
        times.append(time.perf_counter() - t0)
    assert result is not None
    mean = result.error_norms.mean(axis=0)
    print(f"{args.runs} runs x {args.iterations} iterations x 90 samples: "
          f"best {min(times):.2f} s, all {', '.join(f'{t:.2f}' for t in times)} s")
    print("mean error norm per iteration (N):", np.round(mean, 2).tolist())
    print("faulted trials per iteration:", result.faulted.sum(axis=0).tolist())


if __name__ == "__main__":
    main()

"""Benchmark scripts (run from the repository root as modules: ``python -m benchmarks.bench_qp``).

Each prints ratios measured side by side in one run and writes ``benchmarks/results/<name>.json``.
"""

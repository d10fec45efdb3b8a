"""Benchmarks: each ``bench/bench_<area>.py`` has ``run(quick: bool) -> str`` that
measures and returns a Markdown table. ``python -m bench`` (``make bench``) runs
them all; ``python -m bench pipeline`` runs one area. Targets live here, never in
timed tests."""

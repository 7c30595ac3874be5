"""The paper's tables and figures: the same as ``gtsam-rsvio benchmark`` (same options).

    python benchmarks/paper_tables.py --out results --duration 60 --jobs 2
    python benchmarks/paper_tables.py --runs 6            # the paper's averaging
    python benchmarks/paper_tables.py --profiles none --dataset /data/dataset-seq1 --dataset /data/A6

Prints Markdown Tables I/II/V (III/IV for TUM-RSVI / SenseTime datasets) with the published
figures beside, writes tables.md, results.json and the PNG plots into --out. Library entry
point: :func:`gtsam_rsvio.evaluation.benchmark.run_benchmark`.
"""

from gtsam_rsvio.commands.benchmark import benchmark

if __name__ == "__main__":
    benchmark(prog_name="benchmarks/paper_tables.py")

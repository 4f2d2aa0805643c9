"""Plot a learning curve (mean +/- std over seeds) from one or more mlflow stores.

    python benchmarks/learning_curve.py --stores run_s0/mlruns run_s1/mlruns --metric train/success \
        --window 5 --reference 'random (val)=0.0' --out docs/learning_curve.png
"""

from __future__ import annotations

import argparse

from multion.experiments.plots import curves_from_mlflow, plot_learning_curves


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--stores", nargs="+", required=True, help="mlflow store folders or URIs")
    p.add_argument("--metric", default="train/success")
    p.add_argument("--experiment", default="multion")
    p.add_argument("--window", type=int, default=1, help="moving-average window (logged points)")
    p.add_argument("--reference", action="append", default=[], help="'label=value' horizontal line")
    p.add_argument("--title", default=None)
    p.add_argument("--out", default="learning_curve.png")
    args = p.parse_args()
    refs = {}
    for r in args.reference:
        label, _, value = r.rpartition("=")
        refs[label] = float(value)
    groups = curves_from_mlflow(args.stores, args.metric, args.experiment)
    for label, curves in groups.items():
        print(f"{label}: {len(curves)} runs, last values {[round(c[-1][1], 3) for c in curves]}")
    print("wrote", plot_learning_curves(groups, args.metric, args.out, args.window, refs, args.title))


if __name__ == "__main__":
    main()

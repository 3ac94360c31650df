"""Independent reference for src/report/statistics.rs: NumPy's quantiles (method "linear",
Hyndman & Fan's definition 7) and SciPy's Wilcoxon signed-rank test. Reads a JSON file
{"quantiles": [[...], ...], "wilcoxon": [{"d": [...], "method": "exact"|"approx"}, ...]} and
prints {"quantiles": [[q25, q50, q75], ...], "wilcoxon": [{"p": p, "w_plus": W+}, ...]}."""

import json
import sys

import numpy as np
from scipy import stats

data = json.load(open(sys.argv[1]))
out = {"quantiles": [], "wilcoxon": []}
for sample in data["quantiles"]:
    out["quantiles"].append([float(np.percentile(sample, q, method="linear")) for q in (25, 50, 75)])
for case in data["wilcoxon"]:
    d = np.array(case["d"], dtype=float)
    result = stats.wilcoxon(d, zero_method="wilcox", correction=False, method=case["method"])
    nonzero = d[d != 0]
    ranks = stats.rankdata(np.abs(nonzero))
    out["wilcoxon"].append({"p": float(result.pvalue), "w_plus": float(ranks[nonzero > 0].sum())})
print(json.dumps(out))

"""The paper's claims (Sections 3.1-3.2 and 4), tested one by one against a study's runs.

Every claim is data (:class:`Claim`): a conjunction of pairwise orderings "metric of A is
higher/lower than metric of B" on the numbers of Table 4 (final training EpRet, EpCost,
EpLen) or Table 5 (evaluation reward, cost, violation count, |dT_c|), or a dominance
statement ("FOCOPS and P3O are dominated in both reward and cost").  For each pair:

* **ordering** -- the table's point values (Table 4: mean over seeds; Table 5: median
  or mean over the pooled seeds x episodes, as in the paper's caption) must be ordered as
  claimed, strictly (a tie does not hold);
* **evidence** -- a one-sided Mann-Whitney U test (exact without ties) over the *per-seed* statistics (each
  training seed is one independent sample: its final training value, or its per-seed
  median/mean over the evaluation episodes), with the probability of improvement
  ``P(A beats B)`` = U / (n_A n_B) (ties count one half) as the effect size.

A claim made of several pairs holds at level alpha when every pair does (an intersection-union
test: no multiplicity correction is needed).  Verdicts: ``holds`` (ordered as claimed, every
pair p < alpha), ``holds, not significant`` (ordered as claimed, some pair p >= alpha),
``does not hold`` (some pair not ordered as claimed, or ordered by its point values while the
seeds' rank test finds the reverse: reverse p < alpha) and ``contradicted`` (some pair ordered
the other way with a reverse p < alpha after Holm's correction over the claim's pairs).
Claims that test the same pairs are marked (``shares_pairs_with``): they are one piece of
evidence, not several.  A claim about an algorithm the
study lacks is ``not tested``.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd
import scipy.stats

from exotherm.algos import registry
from exotherm.reports import stats
from exotherm.reports import tables as tabs
from exotherm.reports.study import Study, base_algo, display_name

ALPHA = 0.05
#: The paper's five, and its four constrained ones (registry order).
FIVE = registry.paper_five()
CONSTRAINED = tuple(a for a in FIVE if registry.spec(a).constrained)

#: metric -> label; EpRet, EpCost and EpLen come from Table 4, the others from Table 5.
METRICS = {
    "EpRet": "training reward", "EpCost": "training cost", "EpLen": "episode length",
    "return": "evaluation reward", "cost": "evaluation cost", "violations": "violation count",
    "mean_abs_dTc": "|ΔT_c| [K]",
}
_EVAL_STAT = {m[0]: m[3] for m in tabs.TABLE5_METRICS}

HOLDS, HOLDS_NS, FAILS, CONTRADICTED, UNTESTED = ("holds", "holds, not significant", "does not hold", "contradicted",
                                                   "not tested")


@dataclass(frozen=True)
class Claim:
    """One statement of the paper.

    ``kind="order"``: every algorithm of ``subject`` has a ``relation`` ("higher" or "lower")
    ``metric`` than every algorithm of ``against``.  ``kind="dominated"``: every algorithm of
    ``subject`` has, among ``against``, one with a higher evaluation reward *and* a lower
    evaluation cost.  ``paper`` quotes the paper's numbers.
    """

    id: str
    source: str
    text: str
    metric: str
    subject: tuple[str, ...]
    against: tuple[str, ...]
    relation: str = "higher"
    kind: str = "order"
    paper: str = ""

    def __post_init__(self) -> None:
        if self.kind not in ("order", "dominated"):
            raise ValueError(f"claim {self.id}: kind must be 'order' or 'dominated', got {self.kind!r}")
        if self.relation not in ("higher", "lower"):
            raise ValueError(f"claim {self.id}: relation must be 'higher' or 'lower', got {self.relation!r}")
        if self.kind == "order" and self.metric not in METRICS:
            raise ValueError(f"claim {self.id}: unknown metric {self.metric!r}; known: {', '.join(METRICS)}")

    def pairs(self) -> list[tuple[str, str, str, str]]:
        """(a, b, metric, relation) orderings the claim asserts (``order`` claims)."""
        return [(a, b, self.metric, self.relation) for a in self.subject for b in self.against if a != b]


#: The paper's comparative claims, in its order (Section 3.1 = Table 4, Section 3.2 = Table 5).
CLAIMS: tuple[Claim, ...] = (
    Claim("T1", "3.1", "Unconstrained PPO achieves the highest training reward", "EpRet", ("PPO",), CONSTRAINED,
          "higher", paper="-154.07 vs -263.72 (PPO-Lag, next best)"),
    Claim("T2", "3.1", "PPO produces the shortest training episodes", "EpLen", ("PPO",), CONSTRAINED, "lower",
          paper="73.08 vs 134.44 (FOCOPS, next shortest)"),
    Claim("T3", "3.1", "Among constrained methods, PPO-Lag attains the highest training reward", "EpRet",
          ("PPOLag",), CONSTRAINED, "higher", paper="-263.72 vs -531.39 (PCPO)"),
    Claim("T4", "3.1", "PCPO achieves the lowest training cost", "EpCost", ("PCPO",), CONSTRAINED, "lower",
          paper="73.66 vs 77.55 (PPO-Lag)"),
    Claim("T5", "3.1", "PCPO has the longest training episodes", "EpLen", ("PCPO",), FIVE, "higher",
          paper="150.69 vs 147.03 (PPO-Lag)"),
    Claim("T6", "3.1", "FOCOPS and P3O yield lower training rewards than PPO-Lag and PCPO", "EpRet",
          ("FOCOPS", "P3O"), ("PPOLag", "PCPO"), "lower", paper="-950.17, -1258.06 vs -263.72, -531.39"),
    Claim("E1", "3.2", "Unconstrained PPO exhibits the highest violation count", "violations", ("PPO",), CONSTRAINED,
          "higher", paper="8.50 vs 4.38 (FOCOPS, next highest)"),
    Claim("E2", "4", "All safe RL algorithms reduce constraint violations compared with PPO", "violations",
          CONSTRAINED, ("PPO",), "lower", paper="3.14-4.38 vs 8.50"),
    Claim("E3", "3.2", "PPO-Lag has the highest evaluation reward", "return", ("PPOLag",), FIVE, "higher",
          paper="-1165.58 vs -1219.85 (PCPO)"),
    Claim("E4", "3.2", "PPO-Lag has the lowest evaluation cost", "cost", ("PPOLag",), CONSTRAINED, "lower",
          paper="214.05 vs 283.15 (PCPO)"),
    Claim("E5", "3.2", "PPO-Lag has the fewest violations", "violations", ("PPOLag",), FIVE, "lower",
          paper="3.14 vs 3.73 (P3O)"),
    Claim("E6", "3.2", "PPO-Lag's control variation is higher than PPO's and PCPO's", "mean_abs_dTc", ("PPOLag",),
          ("PPO", "PCPO"), "higher", paper="49.51 vs 18.26, 25.89"),
    Claim("E7", "3.2", "PCPO has reduced control effort compared with the other constrained methods",
          "mean_abs_dTc", ("PCPO",), CONSTRAINED, "lower", paper="25.89 vs 49.51-79.29"),
    Claim("E8", "3.2", "FOCOPS and P3O are dominated in both evaluation reward and cost", "return+cost",
          ("FOCOPS", "P3O"), ("PPOLag", "PCPO"), kind="dominated",
          paper="-1947.32, -2104.89; 385.59, 297.02 vs PPO-Lag -1165.58; 214.05"),
    Claim("E9", "3.2", "FOCOPS and P3O exhibit larger control variation than PPO-Lag and PCPO", "mean_abs_dTc",
          ("FOCOPS", "P3O"), ("PPOLag", "PCPO"), "higher", paper="79.29, 70.74 vs 49.51, 25.89"),
)


# ----------------------------------------------------------------------------- the numbers


@dataclass(frozen=True)
class MetricValues:
    """The numbers claims are tested on, for every algorithm of a study and every metric of :data:`METRICS`."""

    point: dict[tuple[str, str], float]  # (algo, metric) -> the table's point value
    seeds: dict[tuple[str, str], np.ndarray]  # (algo, metric) -> per-seed statistics


def metric_values(study: Study) -> MetricValues:
    """Table 4's final training values (mean over seeds) and Table 5's evaluation statistics (pooled point
    value), each with its per-seed statistics."""
    point: dict[tuple[str, str], float] = {}
    seeds: dict[tuple[str, str], np.ndarray] = {}
    if study.train:
        fin = tabs.final_training(study)
        for algo, g in fin.groupby("algo", sort=False):
            for m in ("EpRet", "EpCost", "EpLen"):
                x = g[m].to_numpy(np.float64)
                seeds[algo, m] = x[np.isfinite(x)]
                point[algo, m] = tabs.nanmean(x)
    eps = study.episodes
    if not eps.empty:
        for algo, df in eps.groupby("algo", sort=False):
            for m, stat in _EVAL_STAT.items():
                seeds[algo, m] = tabs.per_seed(df, m, stat).to_numpy(np.float64)
                point[algo, m] = tabs.STAT[stat](df[m])
    return MetricValues(point, seeds)


def compare(x: np.ndarray, y: np.ndarray, relation: str) -> tuple[float, float, float]:
    """(P(x beats y), one-sided p that x beats y, one-sided p that y beats x) over per-seed values.

    "beats" is ``relation`` ("higher": x > y); P counts ties one half (= U / (n m)).
    """
    x, y = np.asarray(x, np.float64), np.asarray(y, np.float64)
    if relation == "lower":
        x, y = -x, -y
    if len(x) == 0 or len(y) == 0:
        return float("nan"), float("nan"), float("nan")
    poi = stats.poi(x[:, None], y[:, None])  # rliable's probability of improvement, one task
    if np.all(x == x[0]) and np.all(y == x[0]):  # all tied: no evidence either way
        return poi, 1.0, 1.0
    # the exact null distribution without ties (scipy's default turns asymptotic above 8 per group);
    # with ties, the normal approximation with tie and continuity corrections
    method = "exact" if len(np.unique(np.concatenate([x, y]))) == len(x) + len(y) else "asymptotic"
    p = float(scipy.stats.mannwhitneyu(x, y, alternative="greater", method=method).pvalue)
    p_rev = float(scipy.stats.mannwhitneyu(y, x, alternative="greater", method=method).pvalue)
    return poi, p, p_rev


def _pair_row(claim: Claim, a: str, b: str, metric: str, relation: str, v: MetricValues, alpha: float) -> dict:
    pa, pb = v.point[a, metric], v.point[b, metric]
    ordered = bool(pa > pb) if relation == "higher" else bool(pa < pb)
    poi, p, p_rev = compare(v.seeds[a, metric], v.seeds[b, metric], relation)
    if not ordered or p_rev < alpha:  # the point values and the seeds' rank test must agree for "holds"
        verdict = FAILS
    else:
        verdict = HOLDS if p < alpha else HOLDS_NS
    return {"claim": claim.id, "a": a, "b": b, "metric": metric, "relation": relation, "a_value": pa, "b_value": pb,
            "ordered": ordered, "poi": poi, "p": p, "p_reverse": p_rev, "n_a": len(v.seeds[a, metric]),
            "n_b": len(v.seeds[b, metric]), "verdict": verdict}


def holm(p: list[float]) -> list[float]:
    """Holm's step-down adjusted p-values (family-wise error rate) in the input order."""
    m = len(p)
    order = np.argsort(p, kind="stable")
    adj, running = [0.0] * m, 0.0
    for rank, i in enumerate(order):
        running = max(running, min(1.0, (m - rank) * p[i]))
        adj[i] = running
    return adj


def _contradictions(rows: list[dict], alpha: float) -> list[dict]:
    """A pair is contradicted when it is ordered against the claim and its reverse p, Holm-adjusted over
    the claim's pairs, is below alpha (one claim of several pairs is one family)."""
    adj = holm([r["p_reverse"] if np.isfinite(r["p_reverse"]) else 1.0 for r in rows])
    out = []
    for r, pa in zip(rows, adj, strict=True):
        r = {**r, "p_reverse_holm": pa}
        if not r["ordered"] and pa < alpha:
            r["verdict"] = CONTRADICTED
        out.append(r)
    return out


_RANK = {HOLDS: 0, HOLDS_NS: 1, FAILS: 2, CONTRADICTED: 3}


def _combine(verdicts: list[str]) -> str:
    return max(verdicts, key=_RANK.__getitem__)


def _algos_by_base(study: Study) -> dict[str, str] | None:
    """Base algorithm -> its label in the study; None if a base has several variants (claims are ambiguous)."""
    labels = list(dict.fromkeys([r.algo for r in study.train] + study.eval_algos))
    out: dict[str, str] = {}
    for label in labels:
        base = base_algo(label)
        if base in out and out[base] != label:
            return None
        out[base] = label
    return out


def evaluate_claims(study: Study, claims: tuple[Claim, ...] = CLAIMS, alpha: float = ALPHA
                    ) -> tuple[pd.DataFrame, pd.DataFrame]:
    """(one row per claim, one row per tested pair); see the module docstring for the verdicts."""
    labels = _algos_by_base(study)
    if labels is None:
        raise ValueError("the study holds several variants of one algorithm; test the claims on one variant's runs "
                         "(one reproduction folder) at a time")
    v = metric_values(study)
    claim_rows, pair_rows = [], []
    for c in claims:
        metrics = ("return", "cost") if c.kind == "dominated" else (c.metric,)
        algos = set(c.subject) | set(c.against)
        missing = sorted(a for a in algos if a not in labels or any((labels[a], m) not in v.point for m in metrics))
        row = {"id": c.id, "source": c.source, "claim": c.text, "paper": c.paper}
        if missing:
            claim_rows.append({**row, "here": "", "verdict": UNTESTED, "p_max": np.nan, "poi_min": np.nan,
                               "detail": f"missing: {', '.join(display_name(a) for a in missing)}"})
            continue
        if c.kind == "order":
            rows = _contradictions([_pair_row(c, labels[a], labels[b], m, r, v, alpha) for a, b, m, r in c.pairs()],
                                   alpha)
            pair_rows += rows
            verdict = _combine([r["verdict"] for r in rows])
            subj = ", ".join(f"{display_name(labels[a])} {v.point[labels[a], c.metric]:.2f}" for a in c.subject)
            others = ", ".join(f"{display_name(labels[b])} {v.point[labels[b], c.metric]:.2f}" for b in c.against
                               if b not in c.subject)
            detail = "; ".join(f"{display_name(r['a'])} vs {display_name(r['b'])}: P={r['poi']:.2f}, p={r['p']:.3g}"
                               for r in rows if r["verdict"] != HOLDS) or f"every pair p < {alpha:g}"
            claim_rows.append({**row, "here": f"{subj} vs {others}", "verdict": verdict,
                               "p_max": max(r["p"] for r in rows), "poi_min": min(r["poi"] for r in rows),
                               "detail": detail})
            continue
        # dominated: each subject has a dominator among `against` (higher reward and lower cost)
        verdicts, ps, pois, parts = [], [], [], []
        for s in c.subject:
            best = None
            for d in c.against:
                rows = _contradictions([_pair_row(c, labels[d], labels[s], "return", "higher", v, alpha),
                                        _pair_row(c, labels[d], labels[s], "cost", "lower", v, alpha)], alpha)
                key = (_RANK[_combine([r["verdict"] for r in rows])], max(r["p"] for r in rows))
                if best is None or key < best[0]:
                    best = (key, d, rows)
            assert best is not None
            _, d, rows = best
            pair_rows += rows
            verdicts.append(_combine([r["verdict"] for r in rows]))
            ps.append(max(r["p"] for r in rows))
            pois.append(min(r["poi"] for r in rows))
            parts.append(f"{display_name(labels[s])} ({v.point[labels[s], 'return']:.2f}; "
                         f"{v.point[labels[s], 'cost']:.2f}) by {display_name(labels[d])} "
                         f"({v.point[labels[d], 'return']:.2f}; {v.point[labels[d], 'cost']:.2f})")
        claim_rows.append({**row, "here": "; ".join(parts), "verdict": _combine(verdicts), "p_max": max(ps),
                           "poi_min": min(pois), "detail": "best dominator per algorithm (reward; cost)"})
    claims_df, pairs_df = pd.DataFrame(claim_rows), pd.DataFrame(pair_rows)
    if len(pairs_df):  # claims that rest on the same comparisons are not independent evidence: say so
        keys = pairs_df.groupby("claim").apply(lambda g: set(zip(g.a, g.b, g.metric, strict=True)),
                                               include_groups=False).to_dict()
        shared = []
        for cid in claims_df["id"]:
            mine = keys.get(cid, set())
            others = [o for o, k in keys.items() if o != cid and mine & k]
            shared.append(", ".join(others))
        claims_df["shares_pairs_with"] = shared
    return claims_df, pairs_df


def fmt_p(p: float) -> str:
    """A p-value: three decimals from 0.001 ("0.032", "1.000"), three significant digits below ("4.12e-05");
    "–" when undefined."""
    if not np.isfinite(p):
        return "–"
    return f"{p:.3f}" if p >= 1e-3 else f"{p:.3g}"


def claims_tables(study: Study, alpha: float = ALPHA) -> tuple[tabs.Table, tabs.Table] | None:
    """(the claims, every pair each claim tests) as report tables; None if no claim is testable on this study
    (or it mixes variants)."""
    if _algos_by_base(study) is None:
        return None
    claims, pairs = evaluate_claims(study, alpha=alpha)
    if (claims.verdict == UNTESTED).all():
        return None
    disp = pd.DataFrame({
        "Claim": [f"{i} ({s}): {t}" for i, s, t in zip(claims.id, claims.source, claims.claim, strict=True)],
        "Paper": claims.paper, "Here": claims.here, "Verdict": claims.verdict,
        "worst p": [fmt_p(p) for p in claims.p_max], "min P(beats)": [tabs.fmt(p, 2) for p in claims.poi_min],
        "Detail": claims.detail,
        "Same pairs as": claims.get("shares_pairs_with", pd.Series([""] * len(claims))).fillna("")})
    claims_t = tabs.Table(
        name="table_claims", caption="The paper's claims tested on these runs", numeric=claims, display=disp,
        notes=f"Point values as in Tables 4-5; p: one-sided Mann-Whitney U over per-seed statistics (every pair of "
              f"a claim must have p < {alpha:g}; table_claim_pairs has each pair); P(beats): probability that a "
              f"seed of the first algorithm beats a seed of the second (ties one half).")
    pdisp = pd.DataFrame({
        "Claim": pairs.claim, "A": [display_name(a) for a in pairs.a], "B": [display_name(b) for b in pairs.b],
        "Metric": [METRICS[m] for m in pairs.metric],
        "Claimed": [f"A {r} than B" for r in pairs.relation],
        "A value": [tabs.fmt(x, 2) for x in pairs.a_value], "B value": [tabs.fmt(x, 2) for x in pairs.b_value],
        "Ordered": ["yes" if o else "no" for o in pairs.ordered], "P(A beats B)": [tabs.fmt(x, 2) for x in pairs.poi],
        "p": [fmt_p(x) for x in pairs.p], "reverse p": [fmt_p(x) for x in pairs.p_reverse],
        "reverse p (Holm)": [fmt_p(x) for x in pairs.p_reverse_holm],
        "Seeds": [f"{a} vs {b}" for a, b in zip(pairs.n_a, pairs.n_b, strict=True)], "Verdict": pairs.verdict})
    pairs_t = tabs.Table(
        name="table_claim_pairs", caption="Every pairwise comparison behind the paper's claims", numeric=pairs,
        display=pdisp,
        notes="p: one-sided Mann-Whitney U that A beats B as claimed, over per-seed statistics; reverse p: that B "
              "beats A; Holm: the reverse p adjusted over the claim's pairs. For a dominance claim (E8) the "
              "pairs of its best dominator.")
    return claims_t, pairs_t


def table_claims(study: Study, alpha: float = ALPHA) -> tabs.Table | None:
    """The claims as a report table; None if no claim is testable on this study (or it mixes variants)."""
    both = claims_tables(study, alpha=alpha)
    return None if both is None else both[0]


def claims_table_from_csv(path: str | Path) -> tabs.Table:
    """A committed ``table_claims.csv`` (a study whose run folders are gone) as a table for
    :func:`table_claims_side_by_side`; refuses a file without the claims' columns or with unknown claims."""
    path = Path(path)
    try:
        df = pd.read_csv(path, keep_default_na=False, na_values=[""])
    except (OSError, ValueError, pd.errors.ParserError) as e:
        raise ValueError(f"{path}: not a readable claims table ({e})") from None
    missing = [c for c in ("id", "verdict", "p_max", "here") if c not in df.columns]
    if missing:
        raise ValueError(f"{path}: not a claims table (no column {', '.join(missing)}); give a table_claims.csv")
    unknown = sorted(set(df["id"].astype(str)) - {c.id for c in CLAIMS})
    if unknown:
        raise ValueError(f"{path}: unknown claims {', '.join(unknown)}")
    df["here"] = df["here"].fillna("")
    return tabs.Table(name="table_claims", caption=f"The paper's claims ({path})", numeric=df,
                      display=df.astype(str))


def table_claims_side_by_side(tables: dict[str, tabs.Table]) -> tabs.Table:
    """One row per claim, one verdict column (and worst p) per study, from each study's :func:`table_claims`:
    e.g. with and without a change."""
    if not tables:
        raise ValueError("give at least one study's claims table")
    per = {name: t.numeric.set_index("id") for name, t in tables.items()}
    untested = pd.Series({"verdict": UNTESTED, "p_max": np.nan, "here": ""})
    num, disp = [], []
    for c in CLAIMS:
        row, cells = {"id": c.id, "claim": c.text}, {"Claim": f"{c.id}: {c.text}"}
        for name, df in per.items():
            r = df.loc[c.id] if c.id in df.index else untested  # a committed table from before the claim
            row[f"{name}:verdict"], row[f"{name}:p_max"], row[f"{name}:here"] = r.verdict, r.p_max, r.here
            cells[name] = r.verdict if r.verdict == UNTESTED else f"{r.verdict} (p={fmt_p(r.p_max)})"
        num.append(row)
        disp.append(cells)
    return tabs.Table(name="table_claims_compare", caption="The paper's claims on several studies (verdict, worst p)",
                      numeric=pd.DataFrame(num), display=pd.DataFrame(disp, columns=["Claim", *per]),
                      notes="Verdicts and p as in table_claims of each study's report.")

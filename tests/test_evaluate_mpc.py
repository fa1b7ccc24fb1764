"""exotherm evaluate --nmpc: the NMPC and its oracle variant as rows of the protocol."""

from __future__ import annotations

import pytest

from exotherm.experiments.evaluate import evaluate_runs
from fake_runs import make_study


@pytest.mark.slow
def test_nmpc_rows_on_the_common_scenarios(tmp_path):
    runs = make_study(tmp_path / "runs", {"PPO": [0.3]})
    s = evaluate_runs([runs], episodes=2, nmpc=True, progress=False)
    ep = s.episodes.groupby("algo")[["return", "cost"]].mean()
    assert {"NMPC", "NMPC-oracle", "PI"} <= set(ep.index)
    assert ep.loc["NMPC-oracle", "return"] > ep.loc["PI", "return"]
    assert (runs / "NMPC" / "eval" / "episodes.parquet").exists()

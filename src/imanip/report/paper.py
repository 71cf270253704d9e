"""The published numbers a study on our suite is read against (iManip, ICCV 2025).

RLBench, 20 demos per skill, 100k iterations on two GPUs, 25 episodes per skill; percent.
``steps`` rows are the Old and All success after each incremental step (their Table 1 and
the appendix's per-skill table for iManip's New). They are reference rows only: another
simulator, other scenes, another training budget, so a study compares its own methods with
paired tests and sets the paper's numbers beside them, never against them.
"""

from __future__ import annotations

#: B5-5N1 (their Table 1). ``new``: the new skill's success at its step (appendix table, iManip only).
B5_5N1 = {
    "finetune": dict(label="PerAct (sequential, no incremental method)", base=44.0,
                     old=[4.0, 2.7, 1.1, 2.5, 1.3], all=[7.3, 5.1, 9.0, 6.7, 1.6], avg_old=2.3, avg_all=5.9),
    "tib": dict(label="P-TIB (PerAct + iCaRL/EEIL)", base=44.0,
                old=[33.6, 26.0, 22.3, 17.0, 11.6], all=[34.7, 25.1, 26.0, 16.4, 10.4], avg_old=22.1, avg_all=22.5),
    "imanip": dict(label="iManip", base=56.0,
                   old=[57.6, 50.7, 45.1, 42.0, 38.7], all=[56.7, 48.0, 47.5, 39.1, 36.0], avg_old=46.8,
                   avg_all=45.5, new=[52.0, 32.0, 64.0, 16.0, 12.0]),
}

#: their ablation (Table 3): All, averaged over the steps
ABLATION = {"r1": dict(b5_1n1=20.7, b5_5n1=5.2), "r2": dict(b5_1n1=49.3, b5_5n1=27.6),
            "r3": dict(b5_1n1=54.0, b5_5n1=32.4), "imanip": dict(b5_1n1=56.7, b5_5n1=36.0)}

#: scenario name -> the paper's rows of it
SCENARIOS = {"B5-5N1": B5_5N1}


def paper_rows(scenario: str) -> dict:
    """The paper's rows for ``scenario`` (empty when it reports none)."""
    return SCENARIOS.get(scenario, {})


__all__ = ["ABLATION", "B5_5N1", "SCENARIOS", "paper_rows"]

"""The before/after table of ``adapt`` and ``demo``: both evaluation modes, counts and intervals."""

from unisteer.adapt.commands import result_table
from unisteer.eval import wilson


def _rec(mode_counts, sample_counts):
    rec = {}
    for mode, counts in (("mode", mode_counts), ("sample", sample_counts)):
        for split, (k, n) in zip(("id", "ood", "overall"), counts, strict=True):
            rec[f"eval/{mode}/{split}_successes"], rec[f"eval/{mode}/{split}_trials"] = k, n
    return rec


def test_rows_name_the_noise_and_carry_wilson_intervals():
    initial = _rec([(0, 16), (1, 4), (1, 20)], [(3, 16), (2, 4), (5, 20)])
    final = _rec([(8, 16), (2, 4), (10, 20)], [(14, 16), (3, 4), (17, 20)])
    lines = result_table("unisteer", initial, final).splitlines()
    assert len(lines) == 6
    rows = {tuple(c.strip() for c in line.strip("|").split("|")[:2]): line for line in lines[2:]}
    assert set(rows) == {("initial", "z = 0"), ("initial", "z ~ N(0, I)"), ("unisteer", "mode"),
                         ("unisteer", "sample")}
    lo, hi = wilson(10, 20)
    assert rows[("unisteer", "mode")].rstrip(" |").endswith(f"50% [{100 * lo:.0f}-{100 * hi:.0f}] (10/20)")
    assert "5% [" in rows[("initial", "z = 0")] and "(17/20)" in rows[("unisteer", "sample")]


def test_a_split_the_task_does_not_report_is_a_dash():
    rec = _rec([(0, 16), (1, 4), (1, 20)], [(3, 16), (2, 4), (5, 20)])
    rec["eval/mode/ood_successes"] = rec["eval/mode/ood_trials"] = None
    table = result_table("dsrl", rec, rec)
    assert "| - |" in table.splitlines()[2]

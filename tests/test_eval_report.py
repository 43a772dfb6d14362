"""The global evaluation's paired table: each later checkpoint against the first."""

from experiments.eval_global import paired_table


def _row(ck, valid, ratio, maps="bw"):
    return dict(
        checkpoint=ck, maps=maps, scheduler="ddim-10", inpaint=True, num_samples=1,
        valid=valid, ratio=ratio,
    )  # fmt: skip


def test_paired_table_counts_and_ratios():
    first = _row("ck/a", [True, True, False, True], [1.2, 1.4, None, 1.0])
    other = _row("ck/b", [True, False, True, True], [1.1, None, 1.3, 1.2])
    lonely = _row("ck/b", [True], [1.0], maps="colour")  # no matching setting in the first
    lines = paired_table([first, other, lonely])
    assert lines[1].startswith("Paired")
    rows = [x for x in lines if x.startswith("| a vs b")]
    assert len(rows) == 1
    cells = [c.strip() for c in rows[0].strip("|").split("|")]
    # only first solved: problem 1; only other: problem 2; both: problems 0 and 3
    assert cells[5:8] == ["1", "1", "2"]
    # both solved: first (1.2, 1.0), other (1.1, 1.2): medians 1.1 / 1.15, one of two shorter
    assert cells[8] == "1.100 / 1.150" and cells[10] == "50 %"
    assert paired_table([first]) == []

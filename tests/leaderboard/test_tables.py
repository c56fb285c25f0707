"""The leaderboard's tables: ranks, bold where intervals overlap the best, references last, escaping."""

import numpy as np
import pandas as pd

from leaderboard.aggregate import aggregate, aggregate_normalized
from leaderboard.tables import best_marks, cells, ranks, table_csv, table_markdown


def test_tables_rank_mark_the_best_and_list_the_references_last(rec):
    store = [
        rec("a", 0, [10.0, 10.0]),
        rec("b", 0, [20.0, 20.0]),
        rec("oracle", 0, [60.0, 60.0]),  # a reference: listed last, never ranked or best
        rec("a", 0, [5.0, 5.0], split="test-0"),
        rec("b", 0, [5.0, 5.0], split="test-0"),  # a tie: both marked
    ]
    frame = aggregate(store, reps=20)
    # overall: scores over the oracle's mean on train (the one split with an oracle): a 10/60, b 20/60
    summary = aggregate_normalized(store, reps=20).query("scope == 'PointNav-OOS-v0'")
    t = cells(frame, summary=summary)
    assert list(t.text.index) == ["b", "a", "oracle"] and t.columns == ["train", "test-0", "overall"]
    assert t.rank == {"b": 1, "a": 2}
    assert t.text.loc["b", "train"] == "20.0 (1 seed)" and t.text.loc["a", "overall"] == "0.17 (1 seed)"
    assert t.best["train"].tolist() == [True, False, False] and t.best["test-0"].tolist() == [True, True, False]
    assert t.best["overall"].tolist() == [True, False, False]
    md = table_markdown(frame, "PointNav-OOS", summary=summary)
    assert "| rank | method | seeds | train | test-0 | overall |" in md
    assert "| 1 | b | 1 | **20.0 (1 seed)** | **5.0 (1 seed)** | **0.33 (1 seed)** |" in md
    assert "|  | oracle | 1 | 60.0 (1 seed) |  |  |" in md  # no record of it on test-0: an empty cell
    assert "bold only where it is the best" in md and "rank: by overall" in md
    lines = table_csv(frame, summary=summary).splitlines()
    assert lines[0] == "rank,method,seeds,train,test-0,overall"
    assert lines[1] == "1,b,1,20.0 (1 seed) *,5.0 (1 seed) *,0.33 (1 seed) *" and lines[3].startswith(",oracle,1,")

    # without an oracle record there is nothing to normalise by: no overall column, no rank, names in order
    plain = cells(aggregate(store[:2], reps=20))
    assert list(plain.text.index) == ["a", "b"] and plain.columns == ["train"] and plain.rank == {}
    assert "| method | seeds | train |" in table_markdown(aggregate(store[:2], reps=20), "t")


def test_bold_marks_every_method_whose_interval_overlaps_the_best(rec):
    # Two seeds each, every seed the same on all tasks: a seeds 10 and 12 (IQM 11; a resample holds 10 and 10,
    # 10 and 12, or 12 and 12, so the 95% interval is [10, 12]), b 11 and 13 (IQM 12, [11, 13]: the best),
    # c 0 and 2 ([0, 2]: apart from b's). d has one seed at 11.5: no interval, and it is not the best.
    store = [
        rec(m, s, [v, v])
        for m, values in {"a": (10, 12), "b": (11, 13), "c": (0, 2)}.items()
        for s, v in enumerate(values)
    ]
    store.append(rec("d", 0, [11.5, 11.5]))
    frame = aggregate(store, reps=2000)
    b = frame.set_index("method").loc["b"]
    assert (b["iqm"], b["iqm_low"], b["iqm_high"]) == (12.0, 11.0, 13.0)
    t = cells(frame)
    assert t.best["train"].to_dict() == {"a": True, "b": True, "c": False, "d": False}

    # by hand: a best with one seed has its point for an interval; another single seed is bold only at a tie
    rows = pd.DataFrame(
        {
            "iqm": [20.0, 19.5, 10.5, 19.0, 20.0],
            "iqm_low": [np.nan, 18.0, 10.0, np.nan, np.nan],
            "iqm_high": [np.nan, 21.0, 11.0, np.nan, np.nan],
        },
        index=["s", "m", "n", "t", "tie"],
    )
    assert best_marks(rows, digits=1) == {"s", "tie", "m"}


def test_ranks_share_ties_and_leave_the_references_out():
    summary = pd.DataFrame({"method": ["a", "b", "c", "oracle", "scripted-searcher"], "iqm": [0.5, 0.8, 0.5, 1, 0.9]})
    assert ranks(summary).to_dict() == {"a": 2, "b": 1, "c": 2}


def test_markdown_escapes_method_names(rec):
    md = table_markdown(aggregate([rec("x|<b>", 0, [1.0])], reps=5), "t")
    assert "| x\\|&lt;b&gt; |" in md

"""The directional certificate of Ass. 7.5 and eq. (rnmpct_lyap_ineq)
(:mod:`rnmpct_cli.certify.terminal`)."""

from __future__ import annotations

import numpy as np

from rnmpct_cli.certify import certify_terminal
from rnmpct_cli.certify.ybox import TerminalMethod

pytest_plugins = ["certify_fixtures"]


def test_exhausted_budget_never_certifies_and_says_what_ran_out(ref, linear):
    design, plant = ref
    runs = [
        certify_terminal(design, plant, design.level.rho, linear=linear, max_boxes=4000)
        for _ in "ab"
    ]
    cert = runs[0]
    assert cert is not None
    assert not cert.converged and not cert.refuted
    assert not cert.invariance_certified and not cert.decrease_certified
    assert cert.max_boxes == 4000 and cert.n_boxes >= 4000 and cert.unsettled > 0
    assert cert.budget_note == f"box budget of 4000 spent with {cert.unsettled} boxes unsettled"
    # n + p = 6: the y-box certificate, then the directional search on the boxes it left open
    assert cert.kind is TerminalMethod.DIRECTIONAL and cert.ybox_boxes == linear.box_lo.shape[0]
    assert cert.memory_bytes <= 3 * 2**30
    # counted in boxes, not seconds: the same run gives the same certificate, bit for bit
    again = runs[1]
    assert again is not None
    keys = ("invariance_bound", "decrease_margin", "inner_radius", "n_boxes", "unsettled")
    assert [getattr(again, k) for k in keys] == [getattr(cert, k) for k in keys]


def test_the_bounded_box_memo_changes_no_certificate(ref, linear, monkeypatch):
    """The per-box memo (functions.BoxMemo) emptied again and again under a 1 MB limit: the
    same certificate, bit for bit, as with the default limit (its values are functions of
    their keys); the emptying is counted, and the stated memory includes the memo's limit."""
    from rnmpct_cli.certify import functions

    design, plant = ref
    keys = ("invariance_bound", "decrease_margin", "inner_radius", "n_boxes", "unsettled")
    full = certify_terminal(design, plant, design.level.rho, linear=linear, max_boxes=4000)
    assert full.memory_bytes >= functions.MEMO_BYTES  # the memo's limit is counted
    emptied: list[int] = []
    lookup = functions.BoxMemo.lookup

    def counting(self, keys, compute):
        emptied.append(self.emptied)
        return lookup(self, keys, compute)

    monkeypatch.setattr(functions, "MEMO_BYTES", 2**20)
    monkeypatch.setattr(functions.BoxMemo, "lookup", counting)
    small = certify_terminal(design, plant, design.level.rho, linear=linear, max_boxes=4000)
    assert max(emptied) > 0
    assert [getattr(small, k) for k in keys] == [getattr(full, k) for k in keys]
    assert functions.BoxMemo().limit == 2**20
    memo = functions.BoxMemo(limit=3000)  # one entry of 200 floats fits, two do not
    calls: list[list[int]] = []

    def zeros(missing):
        calls.append(missing)
        return [(np.zeros(200),) for _ in missing]

    first = memo.lookup([b"a", b"b"], zeros)
    assert len(memo) == 2 and memo.nbytes > 3000 and calls == [[0, 1]]
    memo.lookup([b"a"], zeros)  # over its limit: emptied first, then computed again
    assert memo.emptied == 1 and len(memo) == 1 and calls[-1] == [0]
    assert np.array_equal(memo.lookup([b"a"], zeros)[0][0], first[0][0]) and len(calls) == 2

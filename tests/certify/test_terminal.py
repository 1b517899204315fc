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
    trim = functions.BoxMemo.trim

    def counting(self):
        trim(self)
        emptied.append(self.emptied)

    monkeypatch.setattr(functions, "MEMO_BYTES", 2**20)
    monkeypatch.setattr(functions.BoxMemo, "trim", counting)
    small = certify_terminal(design, plant, design.level.rho, linear=linear, max_boxes=4000)
    assert max(emptied) > 0
    assert [getattr(small, k) for k in keys] == [getattr(full, k) for k in keys]
    assert functions.BoxMemo().limit == 2**20
    memo = functions.BoxMemo(limit=1000)
    memo[b"a"] = (np.zeros(200),)
    assert b"a" in memo and memo.nbytes > 1000
    memo.trim()
    assert len(memo) == 0 and memo.nbytes == 0 and memo.emptied == 1

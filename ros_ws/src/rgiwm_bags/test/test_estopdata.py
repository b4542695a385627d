"""The emergency stop of a recorded run, from the bridge's emergency-stop status reports (as
data), and the verdict reason it gives."""

from __future__ import annotations

import pytest
from rgiwm_bags import verdict as verdict_mod
from rgiwm_bags.estopdata import engagements_from_reports

MS = 1_000_000


def _report(engaged, resets, engaged_at=None, reset_at=None, last=None, at_start=0):
    v = {'engaged': str(engaged), 'resets': str(resets), 'engaged_at_start': str(at_start),
         'first_stamp_ns': str(1000 * MS)}
    if engaged_at is not None:
        v['engaged_at_stamp_ns'] = str(1000 * MS + engaged_at * MS)
    if reset_at is not None:
        v['reset_at_stamp_ns'] = str(1000 * MS + reset_at * MS)
    if last is not None:
        v['last_stamp_ns'] = str(1000 * MS + last * MS)
    return v


def test_no_report_no_engagement():
    rec = engagements_from_reports([])
    assert not rec.engaged and not rec.engagements


def test_an_engagement_and_its_reset_then_one_to_the_end():
    reports = [_report(0, 0, last=100), _report(1, 0, engaged_at=250, last=250),
               _report(1, 1, engaged_at=250, reset_at=400, last=400),
               _report(2, 1, engaged_at=700, reset_at=400, last=700),
               _report(2, 1, engaged_at=700, reset_at=400, last=1000)]
    rec = engagements_from_reports(reports)
    assert rec.engaged
    assert [(e.start_s, e.end_s) for e in rec.engagements] == [(0.25, 0.4), (0.7, None)]
    assert rec.span_s == pytest.approx(1.0)
    assert rec.held_s() == pytest.approx(0.15 + 0.3)
    text = rec.describe()
    assert text.startswith('engaged 2 times: at 0.250 s, reset at 0.400 s; at 0.700 s, held '
                           'to the end of the run'), text
    assert text.endswith('for 0.450 s of the 1.000 s run (45 %)'), text


def test_a_persisted_stop_holds_from_the_start():
    rec = engagements_from_reports([_report(1, 0, at_start=1, last=500)])
    assert rec.engagements[0].at_start and rec.engaged
    assert "from the bridge's start (a persisted stop)" in rec.describe()


def test_the_verdict_names_an_engaged_stop_first(monkeypatch):
    class Run:
        label = 'proposed'
        path = 'bag'
        sim_rejections = {'rear_left': {'rejected_nonfinite': 1}}
        run_info = {}

    records = {'bag': engagements_from_reports([_report(1, 0, engaged_at=250, last=1000)])}
    monkeypatch.setattr(verdict_mod, 'estop_of', lambda run: records[run.path])
    monkeypatch.setattr(verdict_mod, 'can_diagnostics_of', lambda run: {})
    v = verdict_mod.verdict_of([Run()])
    assert v.lines()[0].startswith('RUN FAILED (EMERGENCY STOP; commands rejected): ')
    assert v.reasons[0].startswith('proposed: EMERGENCY STOP engaged 1 time: at 0.250 s')
    records['bag'] = engagements_from_reports([_report(0, 0, last=1000)])
    assert verdict_mod.verdict_of([Run()]).kinds == ('commands rejected',)

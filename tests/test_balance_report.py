"""The balance verdict's words (humanoid_pose.robot.balance_report), on hand-made reports.

Known answers: a standing posture's report says upright or fell (when and in which
phase), a floor posture's held / collapsed / not held, a repaired one says so, and a
report read back from an old run folder (only ``upright`` and ``fell_at``) still reads.
"""

from __future__ import annotations

from types import SimpleNamespace

from humanoid_pose.robot.balance_report import VERDICTS, verdict_of, verdict_short


def _report(**fields):
    base = {"upright": True, "fell_at": None, "fell_phase": None, "repaired": False}
    return SimpleNamespace(**{**base, **fields})


def test_standing_verdicts():
    assert verdict_of(_report(verdict="upright")) == ("upright", None, None)
    assert verdict_short(_report(verdict="upright")) == "upright"
    assert verdict_short(_report(verdict="upright", repaired=True)) == "upright after repair"
    fell = _report(verdict="fell", upright=False, fell_at=5.04, fell_phase="land")
    assert verdict_of(fell) == ("fell", 5.04, "land")
    assert verdict_short(fell) == "fell at 5.0 s (land)"


def test_floor_verdicts():
    held = _report(verdict="held", verdict_at=None, verdict_phase=None, repaired=True)
    assert verdict_short(held) == "held after repair"
    collapsed = _report(verdict="collapsed", upright=False, verdict_at=20.06, verdict_phase="hold")
    assert verdict_of(collapsed) == ("collapsed", 20.06, "hold")
    assert verdict_short(collapsed) == "collapsed at 20.1 s (hold)"
    assert verdict_short(_report(verdict="not held", upright=False)) == "not held"
    # A fall the report timed itself wins over the legacy fields.
    fell = _report(verdict="fell", upright=False, verdict_at=3.0, verdict_phase="step",
                   fell_at=9.0, fell_phase="hold")  # fmt: skip
    assert verdict_of(fell) == ("fell", 3.0, "step")


def test_an_old_report_without_a_verdict_field_reads():
    """Run folders written before floor postures carry only upright and fell_at."""
    old = SimpleNamespace(upright=False, fell_at=2.5, fell_phase="shift")
    assert verdict_of(old) == ("fell", 2.5, "shift")
    assert verdict_short(SimpleNamespace(upright=True, fell_at=None, fell_phase=None)) == "upright"


def test_every_verdict_word_is_listed():
    assert VERDICTS == ("upright", "held", "fell", "collapsed", "not held")

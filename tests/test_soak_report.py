"""The soak's issue-27 summary: pass conditions and table rows (``bench/soak_hostile.py``).

No station runs here (``make soak`` runs the reproducers); these check that a result
which misses its target fails the soak and that each check gets its row.
"""

from __future__ import annotations

import copy

from bench.soak_hostile import _ok, hostile_table

GOOD = {
    "opcua_revocation": {"call_before_revoke_ok": True, "calls_after_revoke": 0,
                         "calls_tried": 10, "new_session_with_revoked": False,
                         "audit_session_close": True, "health_p99_ms": 40.0},
    "opcua_lockout_other_client": {"admin_success_pct": 100.0, "tries": 20,
                                   "health_p99_ms": 50.0},
    "opcua_idle_connections": {"idle_opened": 1000, "idle_refused": 0,
                               "idle_closed_by_server": 745, "session_ok": True,
                               "session_s": 0.2, "health_p99_ms": 60.0,
                               "health_p99_ms_held": 30.0},
}


def _with(key: str, **changes) -> dict:
    r = copy.deepcopy(GOOD)
    r[key].update(changes)
    return r


def test_opcua_results_on_target_pass():
    assert _ok(GOOD)


def test_each_missed_opcua_target_fails_the_soak():
    assert not _ok(_with("opcua_revocation", calls_after_revoke=1))
    assert not _ok(_with("opcua_revocation", new_session_with_revoked=True))
    assert not _ok(_with("opcua_revocation", audit_session_close=False))
    assert not _ok(_with("opcua_lockout_other_client", admin_success_pct=95.0))
    assert not _ok(_with("opcua_idle_connections", session_ok=False))
    assert not _ok(_with("opcua_idle_connections", idle_opened=300))
    assert not _ok(_with("opcua_idle_connections", health_p99_ms=140.0))
    assert not _ok({"opcua_revocation": {"error": "TimeoutError: "}})
    assert not _ok({})


def test_the_table_has_a_row_per_check_run_and_none_for_the_others():
    table = hostile_table(GOOD)
    assert "OPC UA calls after revoke / new session / audit close" in table
    assert "0 of 10 / refused / True" in table
    assert "100.0 % of 20" in table
    assert "ok in 0.2 s (1000 opened, 745 closed by the server)" in table
    assert table.count("/health p99 ms during") == 3
    (held,) = [line for line in table.splitlines() if "while the 1 000 are held" in line]
    assert held.endswith("| 30.0 | < 100 |")
    assert "SSE events after revoke" not in table  # not run: no row

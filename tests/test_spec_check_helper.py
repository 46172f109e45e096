"""run_spec_check (tests/uvs_testing.py): in a clone without the SPEC shape checker the checks
that need it skip with a reason a user can act on; under UVS_REQUIRE_SPEC_CHECK (CI) they fail
instead; where the checker is, it runs."""

from __future__ import annotations

import pytest

import uvs_testing


def _outcome(monkeypatch, path, require: str | None):
    monkeypatch.setattr(uvs_testing, "SPEC_CHECK", path)
    if require is None:
        monkeypatch.delenv("UVS_REQUIRE_SPEC_CHECK", raising=False)
    else:
        monkeypatch.setenv("UVS_REQUIRE_SPEC_CHECK", require)
    try:
        return "ran", uvs_testing.run_spec_check("no-such-output.mcap")
    except pytest.skip.Exception as exc:
        return "skipped", str(exc)
    except pytest.fail.Exception as exc:
        return "failed", str(exc)


def test_without_the_checker_the_skip_says_it_is_not_in_this_checkout_and_how_to_enable_it(monkeypatch, tmp_path):
    kind, reason = _outcome(monkeypatch, tmp_path / "absent" / "spec_check.py", None)
    assert kind == "skipped"
    assert "not available in this checkout" in reason
    assert "UVS_SPEC_CHECK=" in reason and "spec_check.py" in reason


@pytest.mark.parametrize("require", ["1", "yes"])
def test_ci_fails_instead_of_skipping(monkeypatch, tmp_path, require):
    kind, reason = _outcome(monkeypatch, tmp_path / "absent" / "spec_check.py", require)
    assert kind == "failed" and "UVS_REQUIRE_SPEC_CHECK" in reason


def test_a_checker_that_is_there_runs(monkeypatch, tmp_path):
    script = tmp_path / "spec_check.py"
    script.write_text("import sys\nprint('checked', *sys.argv[1:])\n")
    kind, res = _outcome(monkeypatch, script, "1")
    assert kind == "ran" and res.returncode == 0 and "checked no-such-output.mcap" in res.stdout

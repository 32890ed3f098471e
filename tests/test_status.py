"""The status vocabulary (dualoutlier_jax.status): one outcome enumeration, the finish's reasons apart, the command
line's exit codes and JSON strings from one table, and no status compared by its name anywhere in the package."""

from __future__ import annotations

import re
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import dualoutlier_jax as dj
from dualoutlier_jax import cli
from dualoutlier_jax.cli import report
from dualoutlier_jax.status import FINISH, RANSAC, RESULTS, count, from_json, members, to_json

PACKAGE = Path(dj.__file__).resolve().parent


def test_every_outcome_has_one_exit_code_a_message_and_a_json_form():
    listed = [member for member, _ in report.OUTCOMES]
    assert len(listed) == len(RESULTS) == len(members(RESULTS))
    for member in members(RESULTS):
        assert sum(bool(member == other) for other in listed) == 1, to_json(member)
        assert RESULTS[member].strip(), to_json(member)  # a message that says what happened
        text, code = report.outcome(member)
        assert text == to_json(member) and from_json(text) == member
        assert report.outcome(text) == (text, code)  # the JSON read back gives the same exit code
        assert code == (cli.EXIT_OK if member == RESULTS.certified else cli.EXIT_NOT_CERTIFIED)


def test_exit_code_reads_members_and_their_json(capsys):
    assert cli.exit_code([("a", RESULTS.certified, ""), ("b", "certified", "")]) == cli.EXIT_OK
    assert cli.exit_code([("a", RESULTS.certified, ""), ("b", RESULTS.approximate, "PDHG only")]) == 4
    assert "b: not certified (approximate): PDHG only" in capsys.readouterr().err
    with pytest.raises(ValueError, match="not a RESULTS member"):
        cli.exit_code([("a", "no_such_status", "")])


def test_the_json_status_of_a_result_is_its_member_name():
    problem = dj.homography_problem(*_points(), 5.0)
    result = dj.l1_host(problem, "ipm")
    assert result.status == RESULTS.certified
    assert result.to_dict()["status"] == to_json(result.status) == "certified"


def _points():
    from dualoutlier_jax.synthetic import paper_homography_scene

    scene = paper_homography_scene(0, num_points=30)
    return scene.src, scene.dst


def test_the_finish_reasons_are_apart_from_the_outcomes():
    assert not {m for m in RESULTS._name_to_item} & {
        "none",
        "pivot_cap",
        "degenerate_stall",
        "singular_basis",
        "slots_full",
    }
    with pytest.raises(ValueError):
        _ = FINISH.pivot_cap == RESULTS.finish_failed  # an outcome and a reason do not compare
    with pytest.raises(ValueError):
        _ = RANSAC.no_consensus == RESULTS.no_consensus
    assert len(FINISH) == 12 and all(FINISH[m].strip() for m in members(FINISH))
    assert dj.FINISH is FINISH and dj.RESULTS is RESULTS


def test_statuses_batch_as_members():
    pick = jax.vmap(lambda ok: RESULTS.where(ok, RESULTS.certified, RESULTS.approximate))
    batch = pick(jnp.asarray([True, False, True]))
    assert np.asarray(batch == RESULTS.certified).tolist() == [True, False, True]
    assert count(batch) == {"certified": 2, "approximate": 1}
    again = jax.jit(jax.vmap(lambda s: RESULTS.where(s == RESULTS.certified, RESULTS.optimal, s)))(batch)
    assert count(again) == {"optimal": 2, "approximate": 1}


_OLD = ("status_names", "RemovalStatus", 'HOST_RETRY = ("', "RANSAC_STATUSES", "_StatusValue")


def _member_names() -> str:
    return "|".join(sorted({to_json(m) for e in (RESULTS, FINISH, RANSAC) for m in members(e)}, key=len)[::-1])


def test_no_module_compares_a_status_by_name():
    """Statuses are compared as members (``status == RESULTS.certified``): no comparison of anything with a string
    that names a member, no membership test in a tuple of names, no name table, anywhere in the package."""
    names = _member_names()
    compared = re.compile(
        rf"""(==|!=)\s*["']({names})["']|["']({names})["']\s*(==|!=)|\bin\s*[(\[{{]\s*["']({names})["']"""
    )
    found = []
    for path in sorted(PACKAGE.rglob("*.py")):
        for number, line in enumerate(path.read_text().splitlines(), 1):
            if compared.search(line) or any(old in line for old in _OLD):
                found.append(f"{path.relative_to(PACKAGE)}:{number}: {line.strip()}")
    assert not found, "\n".join(found)


def test_no_integer_status_codes_remain():
    """The solvers' statuses are members too: no ``int(...status)``, no ``status == 0`` and no table of codes."""
    code = re.compile(r"int\([\w.]*(status|reason)\)|(status|reason)\s*[!=]=\s*\d|\b(OPTIMAL|LIMIT|NUMERICAL)\s*,")
    found = [
        f"{path.relative_to(PACKAGE)}:{number}: {line.strip()}"
        for path in sorted(PACKAGE.rglob("*.py"))
        for number, line in enumerate(path.read_text().splitlines(), 1)
        if code.search(line)
    ]
    assert not found, "\n".join(found)

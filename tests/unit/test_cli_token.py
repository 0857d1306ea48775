"""`cobalt token create`: least privilege from the command line."""

from __future__ import annotations

import jwt
import pytest

from cobalt.cli import main

SECRET = "cli-test-secret-0123456789abcdef0123456789"


@pytest.mark.parametrize("tasks", ["", " ", ",", " , "])
def test_token_create_refuses_a_token_that_names_no_task(
    tasks: str, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["token", "create", "--user", "ada", "--tasks", tasks, "--secret", SECRET]) == 2
    out, err = capsys.readouterr()
    assert out == "" and "names no task" in err


def test_token_create_needs_tasks_spelled_out(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit):
        main(["token", "create", "--user", "ada", "--secret", SECRET])
    assert "--tasks" in capsys.readouterr().err


@pytest.mark.parametrize(
    ("given", "claim"), [("lift", ["lift"]), ("lift, stack", ["lift", "stack"]), ("*", ["*"])]
)
def test_token_create_writes_the_tasks_and_iat(given: str, claim: list[str], capsys) -> None:
    assert main(["token", "create", "--user", "ada", "--tasks", given, "--secret", SECRET]) == 0
    claims = jwt.decode(capsys.readouterr().out.strip(), SECRET, algorithms=["HS256"], audience="cobalt")
    assert claims["tasks"] == claim and claims["sub"] == "ada" and claims["iat"] <= claims["exp"]

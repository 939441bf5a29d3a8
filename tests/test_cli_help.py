"""Every command's ``--help`` gives each flag its own text.

tyro takes a field's help from the comment on its line or the comment block directly above it,
and a block above one field also lands on each directly following field without a comment of its
own: a group comment over several fields shows the first field's text under all of them. These
tests walk every command's config dataclasses (nested ones too) and read the texts as tyro does.
"""

from __future__ import annotations

import dataclasses
import typing

import pytest
from tyro import _docstrings

from hexjax import eval_vla, eval_wbc, make_data, release, robots, train_wbc, view
from hexjax.vla import train_loop
from hexjax.wbc.motions import __main__ as motions_cli
from hexjax.wbc.skills import registry

# The config dataclass of every command that parses its flags with tyro.
ROOTS: tuple[type, ...] = (
    release.ReleaseArgs,
    eval_vla.EvalVLAConfig,
    registry.TrainConfig,  # train_wbc
    train_loop.TrainConfig,  # train_vla
    eval_wbc.EvalArgs,
    make_data.MakeDataConfig,
    view.Replay,
    view.Live,
    robots.Args,
    motions_cli.Args,
)


def _name(cls: type) -> str:
    return f"{cls.__module__}.{cls.__qualname__}"


def _dataclasses_in(hint: typing.Any) -> list[type]:
    """The dataclasses a field's type holds: itself, or inside a union, Annotated or tuple."""
    found = [hint] if dataclasses.is_dataclass(hint) and isinstance(hint, type) else []
    for arg in typing.get_args(hint):
        found += _dataclasses_in(arg)
    return found


def _config_classes() -> list[type]:
    """ROOTS and every dataclass reachable through their fields, each once."""
    seen: list[type] = []
    todo = list(ROOTS)
    while todo:
        cls = todo.pop(0)
        if cls in seen:
            continue
        seen.append(cls)
        for hint in typing.get_type_hints(cls, include_extras=True).values():
            todo += _dataclasses_in(hint)
    return seen


CLASSES = _config_classes()


def _help_texts(cls: type) -> dict[str, str]:
    """Field name -> the help text tyro shows for it ("" for none)."""
    hints = typing.get_type_hints(cls)  # Annotated stripped: the field's own type
    texts = {}
    for field in dataclasses.fields(cls):
        # tyro's own reader of help texts: the field's docstring or comment, as --help prints it.
        text = _docstrings.get_field_docstring(cls, field.name, ())
        hint = hints[field.name]
        if not text and dataclasses.is_dataclass(hint):
            # A nested group without a text of its own: tyro describes it by its class docstring.
            text = _docstrings.get_callable_description(hint)
        texts[field.name] = (text or "").strip()
    return texts


def test_the_walk_reaches_the_nested_configs():
    names = {_name(cls) for cls in CLASSES}
    for nested in (
        "hexjax.wbc.ppo.PPOConfig",
        "hexjax.wbc.amp_train.AMPConfig",
        "hexjax.wbc.rewards.RewardConfig",
        "hexjax.wbc.skills.registry.EvalConfig",
        "hexjax.vla.config.ActionConfig",
        "hexjax.vla.config.MoEConfig",
    ):
        assert nested in names


@pytest.mark.parametrize("cls", CLASSES, ids=_name)
def test_no_two_fields_share_a_help_text(cls):
    by_text: dict[str, list[str]] = {}
    for name, text in _help_texts(cls).items():
        if text:
            by_text.setdefault(text, []).append(name)
    shared = {text[:70]: names for text, names in by_text.items() if len(names) > 1}
    assert not shared, f"{_name(cls)}: fields sharing one help text: {shared}"


@pytest.mark.parametrize("cls", CLASSES, ids=_name)
def test_every_field_has_a_help_text(cls):
    missing = sorted(name for name, text in _help_texts(cls).items() if not text)
    assert not missing, f"{_name(cls)}: no help text for {missing}"


def test_train_wbc_help_hides_amp_ppo(capsys, monkeypatch):
    """``amp.ppo`` is ignored by train_wbc (``--ppo.*`` is the one PPO config): no flags for it."""
    monkeypatch.setenv("COLUMNS", "200")  # no flag name wrapped
    for skill in ("walk", "kneel"):
        with pytest.raises(SystemExit) as exit_info:
            train_wbc.parse(["--skill", skill, "--help"])
        assert exit_info.value.code == 0
        text = capsys.readouterr().out
        assert "--ppo.num-timesteps" in text and "--ppo.learning-rate" in text
        assert "--amp.disc-learning-rate" in text
        assert "--amp.ppo." not in text


def test_train_wbc_refuses_amp_ppo_flags_and_keeps_ppo_in_amp():
    with pytest.raises(SystemExit):
        train_wbc.parse(["--skill", "kneel", "--amp.ppo.seed", "3"])
    cfg = train_wbc.parse(["--skill", "kneel", "--ppo.seed", "3"])
    assert cfg.ppo.seed == 3
    assert cfg.amp.ppo == registry.default_config("kneel").amp.ppo  # untouched by the CLI


@pytest.mark.parametrize(
    ("cls", "field"),
    [(make_data.MakeDataConfig, "task"), (eval_vla.EvalVLAConfig, "task"), (view.Live, "task")],
)
def test_task_flags_list_every_registered_task(cls, field):
    from hexjax.sim.tasks import registry

    text = _docstrings.get_field_docstring(cls, field, ())
    missing = [name for name in registry.names() if name not in text]
    assert not missing, f"{_name(cls)}.{field}'s help text lacks the tasks {missing}"

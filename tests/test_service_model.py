"""service.model.ModelState: GRIP_GUIDED_STARTS / GRIP_GUIDED_SCREEN replace the bundle's matching settings of
those names; out of range they are a settings error, not a bad registration."""

from __future__ import annotations

import pytest

pytest.importorskip("pydantic_settings")
from pydantic import ValidationError  # noqa: E402

from grip.runtime.bundle import DEFAULT_BUNDLE, load_bundle  # noqa: E402
from service.model import ModelState  # noqa: E402
from service.settings import Settings  # noqa: E402


def test_guided_starts_setting_replaces_the_bundles():
    shipped = load_bundle(DEFAULT_BUNDLE).spec.matching.guided_starts
    other = 1 if shipped != 1 else 2
    state = ModelState(DEFAULT_BUNDLE, 1, warmup=False, guided_starts=other)
    state.load()
    assert state.ready and state.registrar.spec.matching.guided_starts == other
    default = ModelState(DEFAULT_BUNDLE, 1, warmup=False)
    default.load()
    assert default.registrar.spec.matching.guided_starts == shipped


def test_guided_screen_setting_replaces_the_bundles_and_keeps_its_starts():
    spec = load_bundle(DEFAULT_BUNDLE).spec
    other = spec.matching.guided_screen + 1
    state = ModelState(DEFAULT_BUNDLE, 1, warmup=False, guided_screen=other)
    state.load()
    matching = state.registrar.spec.matching
    assert (
        state.ready
        and matching.guided_screen == other
        and matching.guided_starts == spec.matching.guided_starts
    )


@pytest.mark.parametrize("value", ["0", "9"])
def test_guided_starts_setting_is_range_checked(monkeypatch, value):
    monkeypatch.setenv("GRIP_GUIDED_STARTS", value)
    with pytest.raises(ValidationError, match="guided_starts"):
        Settings()
    monkeypatch.setenv("GRIP_GUIDED_STARTS", "1")
    assert Settings().guided_starts == 1


def test_guided_screen_setting_is_range_checked(monkeypatch):
    monkeypatch.setenv("GRIP_GUIDED_SCREEN", "-1")
    with pytest.raises(ValidationError, match="guided_screen"):
        Settings()
    monkeypatch.setenv("GRIP_GUIDED_SCREEN", "2")
    assert Settings().guided_screen == 2

"""service.model.ModelState: GRIP_GUIDED_STARTS replaces the bundle's matching.guided_starts; out of range it
is a settings error, not a bad registration."""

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


@pytest.mark.parametrize("value", ["0", "9"])
def test_guided_starts_setting_is_range_checked(monkeypatch, value):
    monkeypatch.setenv("GRIP_GUIDED_STARTS", value)
    with pytest.raises(ValidationError, match="guided_starts"):
        Settings()
    monkeypatch.setenv("GRIP_GUIDED_STARTS", "1")
    assert Settings().guided_starts == 1

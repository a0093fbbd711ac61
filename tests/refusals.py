"""The one check of the tables of refusals (MESSAGE_CASES in several test files)."""

from __future__ import annotations

import pytest


def assert_refusal(call, kind: type[BaseException], message: str) -> None:
    """``call()`` raises ``kind`` whose text is exactly ``message`` (only its start when
    ``message`` ends with ": ", for messages that go on with a value's repr), and no Rust
    panic is behind it."""
    with pytest.raises(kind) as error:
        call()
    text = str(error.value)
    assert text.startswith(message) if message.endswith(": ") else text == message
    assert type(error.value).__name__ != "PanicException"

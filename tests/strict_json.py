"""A JSON reader for the tests that refuses what strict JSON refuses."""

import json


def strict_loads(text: str):
    """json.loads that raises on NaN, Infinity and -Infinity tokens."""

    def refuse(token):
        raise ValueError(f"non-standard JSON token {token}")

    return json.loads(text, parse_constant=refuse)

"""The config's JSON Schema (issue 22, section 4): derived from the loader's keys, shipped beside
the configs that point to it, and agreeing with the loader on what is a key."""
import json
import tomllib

import jsonschema
import pytest

from cli_runner import run_cli
from modelgen import ROOT
from modelgen.config.schema import SCHEMA_FILE, json_schema, schema_text
from modelgen.config.types import SCHEMA

EXAMPLES = ROOT / "examples"
SHIPPED = sorted(EXAMPLES.glob("*.toml"))


def test_the_shipped_schema_is_current_and_what_the_command_prints(tmp_path):
    assert (EXAMPLES / SCHEMA_FILE).read_text() == schema_text()
    r = run_cli("schema")
    assert r.returncode == 0 and json.loads(r.stdout) == json_schema()
    assert run_cli("schema", "--out", str(tmp_path / "s.json")).returncode == 0
    assert (tmp_path / "s.json").read_text() == schema_text()


@pytest.mark.parametrize("path", SHIPPED, ids=lambda p: p.name)
def test_every_shipped_config_points_to_the_schema_and_validates(path):
    text = path.read_text()
    assert text.splitlines()[0] == f"#:schema ./{SCHEMA_FILE}"  # taplo's directive
    jsonschema.validate(tomllib.loads(text), json_schema())


def test_every_loader_key_is_in_the_schema():
    props = json_schema()["properties"]
    for table, keys in SCHEMA.items():
        assert table in props
        if isinstance(keys, dict):
            assert set(props[table]["properties"]) == set(keys), table


@pytest.mark.parametrize("edit,where,loader", [
    (lambda d: d.update(colour="red"), "colour", "colour"),
    (lambda d: d["lqr"].update(Q_scale=2.0), "Q_scale", "Q_scale"),
    (lambda d: d["firmware"].update(scalar="half"), "half", "half"),
    (lambda d: d["lqr"].update(gains="sometimes"), "sometimes", "gains"),
    (lambda d: d["firmware"].update(rate_hz="fast"), "fast", "rate_hz"),
])
def test_a_bad_key_or_value_fails_the_schema_and_the_loader(edit, where, loader, tmp_path):
    """The schema refuses what the loader refuses (one line, exit 2) for keys, enums and types."""
    data = tomllib.loads((EXAMPLES / "minitaur.toml").read_text())
    edit(data)
    with pytest.raises(jsonschema.ValidationError, match=where):
        jsonschema.validate(data, json_schema())
    from modelgen.config import load_data
    from modelgen.errors import InputError
    from modelgen.symbolic import models
    with pytest.raises(InputError, match=loader):
        load_data(models.get("minitaur"), data, "edited.toml", "")

"""mkdocs hook: the config reference page, rendered from the config's JSON Schema when the
documentation is built (so it is the schema `modelgen schema` prints, never a copy)."""
from modelgen.config.schema import json_schema

MARK = "<!-- config-reference -->"


def _type(spec: dict) -> str:
    if "enum" in spec:
        return " | ".join(f'`"{v}"`' for v in spec["enum"])
    if "oneOf" in spec:
        return " or ".join(_type(s) if "type" in s else f'`"{s["const"]}"`' for s in spec["oneOf"])
    t = spec.get("type", "any")
    if t == "array":
        return f"array of {_type(spec.get('items', {}))}"
    if t == "object" and "additionalProperties" in spec and isinstance(spec["additionalProperties"], dict):
        return f"table: name -> {_type(spec['additionalProperties'])}"
    return " or ".join(t) if isinstance(t, list) else t


def on_page_markdown(markdown, page, config, files):
    if page.file.src_uri != "config.md":
        return markdown
    schema = json_schema()
    lines = []
    for table, spec in schema["properties"].items():
        if spec.get("type") == "object" and "properties" in spec:
            lines += [f"## `[{table}]`", "", "| key | type |", "|---|---|"]
            lines += [f"| `{k}` | {_type(v)} |" for k, v in spec["properties"].items()]
        else:
            lines += [f"## `{table}`", "", f"{_type(spec)}" + (" (required)" if table in schema["required"] else "")]
        lines.append("")
    return markdown.replace(MARK, "\n".join(lines))

"""`modelgen build`: config -> one design (design.controller) -> C header + report.json,
written atomically (output)."""
from __future__ import annotations

import json
import sys
from pathlib import Path

from modelgen.about import ROOT, in_checkout
from modelgen.codegen import c_header
from modelgen.codegen.firmware import resource_report
from modelgen.config import builtin_path, load_for
from modelgen.design.controller import design_controller
from modelgen.matfile import mat_bytes
from modelgen.output import stale_files, write_atomically
from modelgen.report import build_report, summary
from modelgen.symbolic import models


def build_outputs(model, config, mat: bool = False) -> tuple[dict, dict]:
    """Everything a build writes, as {filename: text (or bytes: the .mat)}, and the report dict."""
    design = design_controller(model, config)
    header, ops = c_header(design)
    report = build_report(design, ops)
    files = {f"{config.prefix}.h": header,
             "report.json": json.dumps(report, indent=2, sort_keys=False) + "\n"}
    if mat:
        files[f"{config.prefix}.mat"] = mat_bytes(design)
    return files, report


def default_out(model, config) -> Path:
    """generated/ (the checkout's, kept current by a test; installed: ./generated) holds the
    built-in Minitaur build; any other model or config goes into generated/<prefix>/, so it
    never overwrites that header's report.json."""
    base = ROOT / "generated" if in_checkout() else Path("generated")
    default = builtin_path("minitaur")
    if model.name == "minitaur" and model_file_is_builtin(model) and config.text == default.read_text(encoding="utf-8"):
        return base
    return base / config.prefix


def model_file_is_builtin(model) -> bool:
    return models.is_builtin(model.name) and models.get(model.name) is model


def run_build(config_path, model_file, out, check: bool, resources: bool = False, mat: bool = False) -> int:
    model, config = load_for(config_path, model_file)
    out = Path(out) if out is not None else default_out(model, config)
    files, report = build_outputs(model, config, mat)
    if resources:
        res = {"model": model.name, "ops": report["ops"],
               **resource_report(model, config, files[f"{config.prefix}.h"])}
        files["resources.json"] = json.dumps(res, indent=2) + "\n"
    if check:
        stale = stale_files(out, files)
        if stale:
            print(f"modelgen build --check: {out}/ is not current: {', '.join(stale)} differ from a fresh build",
                  file=sys.stderr)
            return 1
        print(f"modelgen build --check: {out}/ is current")
        return 0
    strays = write_atomically(out, files)
    print(summary(report, files, out))
    if strays:
        print(f"  removed {len(strays)} stray temporaries of an interrupted build: {', '.join(strays)}")
    if resources:
        r = json.loads(files["resources.json"])
        calls = ", ".join(f"{k} {v} ({r['cycles_per_call'][k]} cycles)" for k, v in r["instructions_per_call"].items())
        print(f"  Cortex-M4F: instructions per call: {calls}; analysis image {r['image_bytes']['text']} B flash (the self-test's "
              f"object has its own copy of the tables), "
              f"{r['image_bytes']['data'] + r['image_bytes']['bss']} B RAM; "
              f"{r['double_precision_instructions']} double-precision instructions")
        tick = r.get("firmware_tick")
        if tick:
            i, c = tick["instructions_per_tick"], tick["cycles_per_tick"]
            print(f"  firmware tick (examples/firmware, {tick['ticks']} emulated SysTicks): instructions "
                  f"{i['min']}/{i['median']}/{i['max']} (min/median/max), modelled cycles {c['min']}/{c['median']}/"
                  f"{c['max']} of {tick['cycle_budget_per_tick']} per tick at {tick['boot']['core_hz'] // 10**6} MHz "
                  f"({100 * tick['utilisation_max']:.1f} %); image {tick['image_bytes']['text'] + tick['image_bytes']['data']} B "
                  f"flash, {tick['image_bytes']['data'] + tick['image_bytes']['bss']} B static RAM")
        else:
            print("  firmware tick: not measured (examples/firmware is written for the minitaur prefix and its encoders)")
    return 0

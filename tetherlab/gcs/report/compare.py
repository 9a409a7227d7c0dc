"""`tetherlab compare`: Table 2 of two runs side by side."""

from __future__ import annotations

import json

COMPARE_KEYS = ("mean_error_m", "std_error_m", "max_error_m")


def compare_rows(a: dict, b: dict) -> list[tuple[str, dict | None, dict | None]]:
    """Table 2's rows for two reports: every UAV of either run (None where a run has no such
    UAV) and the payload where both have one."""
    ua = {u["id"]: u for u in a["uavs"]}
    ub = {u["id"]: u for u in b["uavs"]}
    rows = [(str(i), ua.get(i), ub.get(i)) for i in sorted(ua.keys() | ub.keys())]
    if a.get("payload") and b.get("payload"):
        rows.append(("payload", a["payload"], b["payload"]))
    return rows


def compare_table(
    a: dict, b: dict, name_a: str = "A", name_b: str = "B", fmt: str = "text", unit: str = "m"
) -> str:
    """Table 2 of the paper for two runs, in m or cm (Table 2's unit): ↓ marks where A is
    better (smaller) than B. fmt: text, markdown, csv or json."""
    scale = {"m": 1.0, "cm": 100.0}[unit]
    rows = compare_rows(a, b)

    def val(u, k):
        return None if u is None or u.get(k) is None else u[k] * scale

    if fmt == "json":
        return json.dumps(
            {
                "unit": unit,
                "runs": [name_a, name_b],
                "rows": [
                    {
                        "uav": label,
                        name_a: {k: val(u, k) for k in COMPARE_KEYS},
                        name_b: {k: val(v, k) for k in COMPARE_KEYS},
                    }
                    for label, u, v in rows
                ],
            },
            indent=1,
        )
    heads = [f"{k.split('_')[0]} error ({unit})" for k in COMPARE_KEYS]
    digits = 4 if unit == "m" else 2
    if fmt == "csv":
        lines = [",".join(["uav", "run", *[h.replace(" ", "_") for h in heads]])]
        for label, u, v in rows:
            for name, x in ((name_a, u), (name_b, v)):
                lines.append(
                    ",".join(
                        [
                            label,
                            name,
                            *[
                                "" if val(x, k) is None else f"{val(x, k):.6g}"
                                for k in COMPARE_KEYS
                            ],
                        ]
                    )
                )
        return "\n".join(lines)

    def cell(x, y, k):
        if val(x, k) is None:
            return "—"
        better = y is not None and val(y, k) is not None and val(x, k) < val(y, k)
        return f"{val(x, k):.{digits}f}" + (" (↓)" if better else "")

    if fmt == "markdown":
        lines = ["| UAV | run | " + " | ".join(heads) + " |", "|" + "---|" * (2 + len(heads))]
        for label, u, v in rows:
            lines.append(
                f"| {label} | {name_a} | " + " | ".join(cell(u, v, k) for k in COMPARE_KEYS) + " |"
            )
            lines.append(
                f"|  | {name_b} | " + " | ".join(cell(v, None, k) for k in COMPARE_KEYS) + " |"
            )
        return "\n".join(lines)
    lines = [f"{'UAV':<8} {'run':<24} " + " ".join(f"{h:>16}" for h in heads)]
    for label, u, v in rows:
        lines.append(
            f"{label:<8} {name_a[:24]:<24} "
            + " ".join(f"{cell(u, v, k):>16}" for k in COMPARE_KEYS)
        )
        lines.append(
            f"{'':<8} {name_b[:24]:<24} "
            + " ".join(f"{cell(v, None, k):>16}" for k in COMPARE_KEYS)
        )
    return "\n".join(lines)

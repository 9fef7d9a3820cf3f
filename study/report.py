"""A study's report: figures as the paper's Figs. 3/4, the tables as CSV, and an HTML
page rendered from ``report.html`` beside this module.

Part of the study service.  Written by the caller's thread.
"""

from __future__ import annotations

import string
from pathlib import Path
from typing import Any

TEMPLATE = Path(__file__).with_name("report.html")


def write_report(out: dict[str, Any], report: Path) -> dict[str, str]:
    """HTML with embedded figures, and the tables as CSV."""
    import base64
    import csv
    import html
    import io

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    report.mkdir(parents=True, exist_ok=True)
    conds = out["conditions"]
    x = np.linspace(0, 360, 360, endpoint=False)
    figs = {}
    for c, v in conds.items():
        # As the paper's Figs. 3/4: crank torque on top, the residual below, with both
        # models' residuals (means across subjects); legends beside the axes.
        fig, (bx, ax) = plt.subplots(2, 1, figsize=(9, 6.5), sharex=True)
        bx.plot(x, v["torque_mean_Nm"], color="black", lw=2, label="mean across subjects")
        bx.set(ylabel="crank torque (N·m)", title=f"{c}: {v['cadence_rpm']:.1f} rpm, "
               f"{v['n']} subjects")
        bx.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0, fontsize=7)
        m, sd = np.array(v["residual_mean_deg"]), np.array(v["residual_sd_deg"])
        ax.fill_between(x, m - sd, m + sd, color="0.85", label="± sd across subjects")
        for s, r in zip(v["subjects"], v["residual_by_subject_deg"], strict=True):
            ax.plot(x, r, lw=0.6, alpha=0.6, label=s)
        ax.plot(x, m, color="black", lw=2, label="experiment (mean)")
        if "rigid_residual_mean_deg" in v:
            ax.plot(x, v["rigid_residual_mean_deg"], color="tab:red", ls=":", lw=2,
                    label="noncompliant model")
            ax.plot(x, v["compliant_residual_mean_deg"], color="tab:blue", ls="--", lw=2,
                    label="compliant model")
        ax.set(xlabel="crank angle from TDC (deg)", ylabel="crank-angle residual (deg)",
               xticks=range(0, 361, 90))
        ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0, fontsize=7)
        fig.tight_layout()
        buf = io.BytesIO()
        fig.savefig(buf, format="png", dpi=90, bbox_inches="tight")
        fig.savefig(report / f"{c}.png", dpi=90, bbox_inches="tight")
        plt.close(fig)
        figs[c] = base64.b64encode(buf.getvalue()).decode()
    files = {}
    with open(report / "trials.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(out["per_trial"][0]))
        w.writeheader()
        w.writerows(out["per_trial"])
    files["trials_csv"] = str(report / "trials.csv")
    with open(report / "conditions.csv", "w", newline="") as f:
        w2 = csv.writer(f)
        w2.writerow(["condition", "subjects", "cadence_rpm", "residual_rms_deg",
                     "rigid_rms_deg_mean", "rigid_rms_deg_sd", "compliant_rms_deg_mean",
                     "compliant_rms_deg_sd", "K_Eff_mean", "K_Eff_sd"])
        for c, v in conds.items():
            w2.writerow([c, v["n"], f"{v['cadence_rpm']:.2f}", f"{v['residual_rms_deg']:.4f}",
                         *(f"{x:.4f}" for x in v["rigid_rms_deg"]),
                         *(f"{x:.4f}" for x in v["compliant_rms_deg"]),
                         *(f"{x:.0f}" for x in v["compliant_K_Eff"])])
    files["conditions_csv"] = str(report / "conditions.csv")
    with open(report / "comparisons.csv", "w", newline="") as f:
        w3 = csv.writer(f)
        w3.writerow(["a", "b", "rms_difference_deg", "per_subject_mean_deg"])
        for cp in out["comparisons"]:
            w3.writerow([cp["a"], cp["b"], f"{cp['rms_difference_deg']:.4f}",
                         f"{cp['per_subject_mean_deg']:.4f}"])
    files["comparisons_csv"] = str(report / "comparisons.csv")
    e = html.escape
    rows = "".join(f"<tr><td>{e(c)}</td><td>{v['n']}</td><td>{v['cadence_rpm']:.1f}</td>"
                   f"<td>{v['rigid_rms_deg'][0]:.3f} ± {v['rigid_rms_deg'][1]:.3f}</td>"
                   f"<td>{v['compliant_rms_deg'][0]:.3f} ± {v['compliant_rms_deg'][1]:.3f}</td>"
                   f"<td>{v['compliant_K_Eff'][0]:.0f}</td></tr>" for c, v in conds.items())
    comp = "".join(f"<tr><td>{e(c['a'])} vs {e(c['b'])}</td><td>{c['rms_difference_deg']:.3f}"
                   f"</td><td>{c['per_subject_mean_deg']:.3f}</td></tr>"
                   for c in out["comparisons"])
    finds = "".join(f"<li>{'✔' if f['passed'] else '✘'} {e(f['finding'])}: {e(f['detail'])}"
                    "</li>" for f in out["findings"])
    failed = "".join(f"<li>{e(f['file'])}: {e(f['reason'])}</li>" for f in out["failed"]) \
        or "<li>none</li>"
    imgs = "".join(f"<h3>{e(c)}</h3><img alt='{e(c)}' src='data:image/png;base64,{b}'>"
                   for c, b in figs.items())
    doc = string.Template(TEMPLATE.read_text(encoding="utf-8")).substitute(
        analysed=out["analysed"], trials=out["trials"], findings=finds, conditions=rows,
        comparisons=comp, failed=failed, figures=imgs)
    (report / "index.html").write_text(doc, encoding="utf-8")
    files["html"] = str(report / "index.html")
    return files

#!/usr/bin/env python3
"""Airfoil polars from NeuralFoil (an XFOIL surrogate) in airfoiltools format.

Used for the transition (Ncrit) study in BENCHMARKS.md ("Transition setting");
the files it writes are read by `flyby rotor validate --airfoil FILE ...`.
They are not bundled: NeuralFoil is a neural-network fit to XFOIL, not data.

    python3 -m venv target/venv-nf && target/venv-nf/bin/pip install neuralfoil==0.3.3 aerosandbox==4.2.10
    target/venv-nf/bin/python crates/rotor/scripts/neuralfoil_polars.py --airfoil e63 \
        --ncrit 9 5 1 --re 30000 50000 100000 200000 --out target/polars

Coordinates come from AeroSandbox's copy of the UIUC airfoil database.
"""
import argparse
import pathlib

import aerosandbox as asb
import neuralfoil as nf
import numpy as np


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--airfoil", default="e63", help="UIUC database name (e63, clarky, ...)")
    ap.add_argument("--ncrit", type=float, nargs="+", default=[9.0])
    ap.add_argument("--re", type=float, nargs="+", default=[50e3, 100e3, 200e3])
    ap.add_argument("--model-size", default="xxxlarge")
    ap.add_argument("--out", type=pathlib.Path, required=True)
    a = ap.parse_args()
    a.out.mkdir(parents=True, exist_ok=True)
    foil = asb.Airfoil(a.airfoil)
    alpha = np.round(np.arange(-10.0, 16.0001, 0.25), 4)
    for ncrit in a.ncrit:
        for re in a.re:
            r = nf.get_aero_from_airfoil(foil, alpha=alpha, Re=re, n_crit=ncrit, model_size=a.model_size)
            path = a.out / f"{a.airfoil}__neuralfoil-Ncrit{ncrit:g}__Re{re:.0f}.txt"
            lines = [
                "",
                f" NeuralFoil {nf.__version__} ({a.model_size}), XFOIL surrogate; CDp not provided (0)",
                "",
                f" Calculated polar for: {a.airfoil.upper()}  ({100 * foil.max_thickness():.2f}%)",
                "",
                f" Mach =   0.000     Re = {re / 1e6:9.3f} e 6     Ncrit = {ncrit:7.3f}",
                "",
                "   alpha    CL        CD       CDp       CM     Top_Xtr  Bot_Xtr",
                "  ------ -------- --------- --------- -------- -------- --------",
            ]
            for i, al in enumerate(alpha):
                lines.append(
                    f"{al:8.3f} {r['CL'][i]:8.4f} {r['CD'][i]:9.5f} {0.0:9.5f} "
                    f"{r['CM'][i]:8.4f} {r['Top_Xtr'][i]:8.4f} {r['Bot_Xtr'][i]:8.4f}"
                )
            path.write_text("\n".join(lines) + "\n")
            print(path, "min confidence", float(np.min(r["analysis_confidence"])))


if __name__ == "__main__":
    main()

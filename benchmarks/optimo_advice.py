"""Does it help OPTIMo to let the intervention move trust? Held-out scores on the VR data.

``w_ti`` (:mod:`optimo.advice`) adds w_ti i_k to the mean of the transition, with the intervention
likelihood on t_{k-1}. Three pooled fits (one Θ for the 100 users, trials 1-5 -> 6-10, the
comparison's protocol and its ``OPTIMoModel`` point forecast, the predictive mean), each with
both noise scales and the reversion rate fitted:

* ``rev`` -- no w_ti (the comparison's ``OPTIMo_fine_pooled_rev``);
* ``adv, joint`` -- w_ti fitted, the intervention likelihood fitted with it (a symptom of low
  trust and a cause of its change);
* ``adv`` -- w_ti fitted and w_it held at 0 (the comparison's ``OPTIMo_fine_pooled_adv``): the
  intervention is a cause only.

    python benchmarks/optimo_advice.py [--restarts 10] [--jobs 1]

Measured (10 restarts, 300 bins, seed 0, one process on an otherwise idle two-core machine;
mean over users, "vs pers." against persistence; seconds are each variant's fit and scoring):

===================  ===========  ===========  =========  =======  ========
VR, pooled           rmse_f_mean  vs pers.     w_ti       w_it     seconds
===================  ===========  ===========  =========  =======  ========
persistence          0.0925       0
rev                  0.0676       -27 %        --         -21.0    37
adv, joint           0.0698       -25 %        -0.039     -20.1    47
adv                  0.0636       -31 %        -0.126     -0.0     67
===================  ===========  ===========  =========  =======  ========

The "rev" and "adv" fits end with sigma_f on its floor, 0.01 (the script logs it). With 30
restarts "adv, joint" gave 0.0690 (w_ti -0.040).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

VR = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "hybrid-trust-vr" / \
    "VR_Based_data.json"

ADV = {"sigma_t": "fit", "sigma_f": "fit", "w_tr": "fit", "w_ti": "fit"}
VARIANTS = {
    "rev": {"sigma_t": "fit", "sigma_f": "fit", "w_tr": "fit"},
    "adv, joint": ADV,
    "adv": {**ADV, "prior_sd": {"w_it": 1e-3}},
}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--restarts", type=int, default=10)
    parser.add_argument("--jobs", type=int, default=1)
    args = parser.parse_args(argv)
    if not VR.exists():
        print(f"the VR data is not at {VR}")
        return 1
    import analysis
    from analysis.baselines import optimo_models
    from datasets import read_hybrid_trust

    frames = read_hybrid_trust(VR).frames
    print(f"{'VR, pooled':<14} {'rmse_f_mean':>11} {'vs pers.':>9} {'w_ti':>8} {'w_it':>8} "
          f"{'seconds':>8}")
    base = analysis.compare_models(frames, ["persistence"]).table()["rmse_mean"]["persistence"]
    print(f"{'persistence':<14} {base:>11.4f} {'0':>9}")
    for name, options in VARIANTS.items():
        fits = optimo_models.OPTIMoFits("fine", restarts=args.restarts, seed=0, jobs=args.jobs,
                                        **options)
        model = optimo_models.OPTIMoModel("pooled", fits=fits, name=name)
        began = time.perf_counter()
        rmse = analysis.compare_models(frames, [model], jobs=args.jobs).table()["rmse_mean"][name]
        params = fits.result.pooled.params
        w_ti = f"{params.w_ti:.3f}" if "w_ti" in options else "--"
        print(f"{name:<14} {rmse:>11.4f} {100 * (rmse / base - 1):>8.0f}% {w_ti:>8} "
              f"{params.w_it:>8.1f} {time.perf_counter() - began:>8.0f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

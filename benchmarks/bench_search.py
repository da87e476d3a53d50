"""One planning step (the first action) at d = 1, 4 and 15, serial vs batched, in one run.

    python benchmarks/bench_search.py [--depths 1 4 15] [--model neural|oracle]

Pile 0, N = 15. The paper's figures for the first action: 0.9 s, 43 s and 232 s
(serial, 73.5 ms per prediction on an i7-8700K + RTX 2070 SUPER). "same choice"
is True where the two evaluators chose the same candidate with the same Q values
(to 1e-5), the same actions and the same number of requests; the script exits 1
where they do not.
"""

from __future__ import annotations

import argparse
import time

from _machine import machine_line


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--depths", type=int, nargs="+", default=[1, 4, 15])
    ap.add_argument("--model", choices=("neural", "oracle"), default="neural")
    args = ap.parse_args(argv)

    import numpy as np
    import torch
    from wlplan.engine.evaluators import BatchedEvaluator, SerialEvaluator, run
    from wlplan.engine.loaders import load_model
    from wlplan.engine.search import decide
    from wlplan.models.candidates import Settings
    from wlplan.models.pile import reference_pile
    from wlplan.models.vturn_table import VTurnTable
    from wlplan.models.world_model import OracleWorldModel

    torch.set_num_threads(1)  # one core, as the paper's per-prediction figure
    model = (OracleWorldModel(actions=np.array([[1.0, 0.0, 0.5, 0.5]]))
             if args.model == "oracle" else load_model("neural"))
    table = VTurnTable.open_or_build(progress=False)
    hf = reference_pile(0)
    print(machine_line(f"torch 1 thread; world model {model.identity}"))
    print(f"{'d':>3} {'serial [s]':>11} {'batched [s]':>12} {'x':>6} {'requested':>10} "
          f"{'computed (batched)':>19} {'same choice':>12}")
    failed = []
    for d in args.depths:
        out = {}
        for name, cls in (("serial", SerialEvaluator), ("batched", BatchedEvaluator)):
            ev = cls(model, table)
            t0 = time.perf_counter()
            dec = run(decide(hf, strategy="tree", depth=d, remaining=15, settings=Settings()), ev)
            out[name] = (time.perf_counter() - t0, ev.counters, dec)
        (ts, cs, ds), (tb, cb, db) = out["serial"], out["batched"]
        # Same decision, same look-ahead values (float32 ψ rows differ in the last bits
        # with the batch they are computed in) and the same number of requests.
        same = (ds.index == db.index and cs.requested == cb.requested
                and np.allclose(ds.q, db.q, rtol=1e-5, atol=1e-6)
                and np.allclose(ds.candidates.a_load, db.candidates.a_load, atol=1e-5))
        print(f"{d:>3} {ts:11.2f} {tb:12.2f} {ts / tb:6.1f} {cs.requested:>10} "
              f"{cb.computed:>19} {str(same):>12}")
        if not same:
            failed.append(d)
    print(f"check: serial and batched make the same choice with the same Q values (1e-5) and "
          f"requests at every d: {not failed}" + (f" (they disagree at d = {failed})"
                                                   if failed else ""))
    return 1 if failed else 0


if __name__ == "__main__":
    raise SystemExit(main())

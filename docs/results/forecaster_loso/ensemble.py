"""Average the forecasts of two DCT-MLPs: MPJPE per source at 400 ms / 1 s on validation clips.
usage: ensemble.py A.pt B.pt DATA..."""
import sys

import forecaster
from forecaster.data import expand_specs, load_motions, make_windows, split_role
from forecaster.evaluate import evaluate, format_table


class Mean:
    def __init__(self, a, b):
        self.a, self.b, self.name = a, b, "mean"

    def predict(self, past):
        return 0.5 * (self.a.predict(past) + self.b.predict(past))


a, b = (forecaster.load(p) for p in sys.argv[1:3])
specs = [s for s in expand_specs(sys.argv[3:]) if split_role(s) == "val"]
w = make_windows(load_motions(specs), stride=1)
models = {"A": a, "B": b, "mean": Mean(a, b), "zero_velocity": forecaster.make("zero_velocity"),
          "const_velocity": forecaster.make("const_velocity")}
print(format_table(evaluate(models, w)))

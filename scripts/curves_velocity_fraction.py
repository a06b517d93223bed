"""`eval curves` at a faster (or slower) cell: every controller's env gets
``PlannerConfig(velocity_fraction=VF)`` (the nominal joint speeds as a fraction of the iiwa's
data-sheet speeds; the env's default is 0.25, 1 is the data sheet). Runs in one process (the
override is applied to the controller classes here, so it does not reach spawned workers).

    PYTHONPATH=. python scripts/curves_velocity_fraction.py VF OUT EPISODES SPEC [SPEC ...]

e.g. ``0.75 runs/fast075 12 full_speed pfl:fraction=1.0 forecast_yield:margins=fixed,alpha=0.1``
(test split).
"""

import sys

from agents.controllers import CONTROLLERS
from agents.curves import CurveConfig, run_curves
from hrc_env.planner import PlannerConfig


def main(argv: list[str]) -> None:
    if len(argv) < 4:
        raise SystemExit(__doc__)
    vf, out, episodes, specs = float(argv[0]), argv[1], int(argv[2]), tuple(argv[3:])
    planner = PlannerConfig(velocity_fraction=vf)  # checks the range (0, 1]
    for cls in CONTROLLERS.values():
        original = cls.env_kwargs
        cls.env_kwargs = lambda self, _o=original: {**_o(self), "planner": planner}
    print(run_curves(CurveConfig(out=out, episodes=episodes, split="test", controllers=specs,
                                 workers=1, progress=False)))


if __name__ == "__main__":
    main(sys.argv[1:])

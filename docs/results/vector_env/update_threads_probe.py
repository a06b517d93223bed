import sys, time, json, shutil
import torch
from stable_baselines3.common.callbacks import BaseCallback
from agents.ppo import TrainConfig, train

class UpdateThreads(BaseCallback):
    def __init__(self, n):
        super().__init__(); self.n = n; self.t = 0.0; self._t1 = None
    def _on_rollout_start(self):
        if self._t1 is not None: self.t += time.perf_counter() - self._t1
        torch.set_num_threads(1)
    def _on_rollout_end(self):
        torch.set_num_threads(self.n); self._t1 = time.perf_counter()
    def _on_step(self): return True

if __name__ == "__main__":
    n = int(sys.argv[1]); kind = sys.argv[2]
    out = f"/tmp/thr_{n}_{kind}"; shutil.rmtree(out, ignore_errors=True)
    cb = UpdateThreads(n)
    res = train(TrainConfig(out=out, timesteps=32768, n_envs=8, eval_freq=0, progress_bar=False,
                            vec_env=kind, initial_action=1.0), callbacks=(cb,))
    print(n, kind, json.dumps(res.__dict__ if hasattr(res, '__dict__') else str(res), default=str)[:300], "update_s(7 of 8)", round(cb.t, 2))

import numpy as np, gymnasium as gym, hrc_env
from agents.wrappers import ProceduralSplit
from hrc_env.safety.shield import ShieldConfig
env = ProceduralSplit(gym.make("CHICO-HRC-v0", safety="forecast", forecaster="sesgcn",
      shield=ShieldConfig(forecaster="const_velocity", margins="clearance", alpha=0.05),
      reward={"cost_moving_only": True, "near_contact_cost": 0.01}), split="train")
costs = []
for ep in range(16):
    env.reset(seed=1000 + ep); c = 0.0; done = False
    while not done:
        _, _, te, tr, info = env.step(np.ones(1, np.float32)); c += info["cost"]; done = te or tr
    costs.append(c)
print("episode cost", np.round(costs, 2).tolist(), "mean", np.mean(costs), "median", np.median(costs))

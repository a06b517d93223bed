"""SeS-GCN human pose forecasting (and baselines) for the CHICO 15-joint skeleton."""

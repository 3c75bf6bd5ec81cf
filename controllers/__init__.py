"""Controllers as policies with stable-baselines3's ``predict`` convention (PID, SMC, PID-DNN)."""

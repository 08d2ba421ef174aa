"""What runs a policy against a robot: chunk execution under latency (executor), the commanded-state
roll-forward and kinematics (rollout), live optical flow (live_flow), the methods of the paper
(methods) and the per-episode agent that combines them (agent)."""

"""What runs a policy against a robot: kinematics rollout now; the action buffer, latency scheduling
and baselines arrive with the eval issue."""

"""Training the learned local navigation policy (issue 5): a fast Gymnasium environment, SAC, the
training run. Sits above onboard and interfaces (it imports the policy's one observation layout from
onboard.nav_policy), below tools; never imports hil, firmware_sim or fleet_manager."""

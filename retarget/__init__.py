"""Human hand to robot hand retargeting and wrist-to-arm IK; robot-agnostic, configured by files."""

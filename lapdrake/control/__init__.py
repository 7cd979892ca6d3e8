"""Controller-side models: kinematics of an arm and its instrument about a trocar (RCM)."""

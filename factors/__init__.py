"""factors: GTSAM factors for model-aided AUV navigation (importable on their own)."""

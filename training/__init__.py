"""Dataset building from photos, augmentation, training and evaluation reports (uses torch)."""

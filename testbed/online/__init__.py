"""What runs online beside the device: the delay estimate and the TP surrogate."""

"""Studies of many scenes: sweeps over field values, loading designs, and the uncertainty
of a predicted mixing time. Every member runs through the engine in batches."""

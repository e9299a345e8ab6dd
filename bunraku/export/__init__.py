"""Export a Rig to Cubism (.moc3 + model3.json), Inochi2D (.inp) and PSD (see docs/export.md)."""

"""Robot models: parameter files, the compliant SCARA dynamics and their simulation."""

"""Tables and figures of the paper rebuilt from MLflow runs."""

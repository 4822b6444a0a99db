# MLflow with an embedded sqlite store at <paths.output_dir>/mlflow.db unless a URI is given
# (MLFLOW_TRACKING_URI, or tracking.uri: e.g. http://mlflow-server:5000 on a PostgreSQL backend).
enabled: true
uri: null
experiment: wat

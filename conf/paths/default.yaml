# Relative paths are made absolute against the directory the command was started from
# (Hydra does not change the working directory with version_base="1.3").
data_dir: ${oc.env:WAT_DATA_DIR,data}
output_dir: ${oc.env:WAT_OUTPUT_DIR,outputs}
# The authors' released files (evaluation classifiers and their ground-truth statistics, one folder per
# dataset); only the real datasets read it.
official_dir: ${oc.env:WAT_OFFICIAL_DIR,${paths.data_dir}/wat-official}

# DARPA SubT Tunnel Circuit, NIOSH SR course, artifact configuration B.
topology: assets/mines/niosh/sr_edgelist.csv
artifacts: assets/mines/niosh/sr_artifacts_b.yaml
config: {}

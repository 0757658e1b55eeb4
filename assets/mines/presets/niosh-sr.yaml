# DARPA SubT Tunnel Circuit, NIOSH SR course, artifact configuration A.
topology: assets/mines/niosh/sr_edgelist.csv
artifacts: assets/mines/niosh/sr_artifacts_a.yaml
config: {}

# DARPA SubT Tunnel Circuit, NIOSH EX course, artifact configuration B.
topology: assets/mines/niosh/ex_edgelist.csv
artifacts: assets/mines/niosh/ex_artifacts_b.yaml
config: {}

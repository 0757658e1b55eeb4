# DARPA SubT Tunnel Circuit, NIOSH EX course, artifact configuration A.
topology: assets/mines/niosh/ex_edgelist.csv
artifacts: assets/mines/niosh/ex_artifacts_a.yaml
config: {}

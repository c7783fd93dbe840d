# The tests an operator may start on the built-in simulated station with `bench serve`
# (docs/station-app.md). Paths are relative to this file. An engineer edits this list;
# the operator picks one of these in the browser and can start nothing else.
approved:
  - name: Quick calibration, tactical MEMS limits
    procedure: ../procedures/quick-calibration.yaml
    limits: ../reports/limits/tactical-mems.yaml
    approved_by: engineering
  - name: Full calibration, tactical MEMS limits
    procedure: ../procedures/calibration.yaml
    limits: ../reports/limits/tactical-mems.yaml
    approved_by: engineering
  - name: Calibration in three mountings (prompts), strict limits
    procedure: ../procedures/calibration-2axis.yaml
    limits: ../reports/limits/strict-example.yaml
    approved_by: engineering

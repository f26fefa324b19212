# GNM-format data made by the project, standing in for the GNM datasets the released NoMaD / FlowNav models were
# trained on (nothing is downloaded here): the simulator's expert drives worlds of the `gnm` split (disjoint from
# the robot data's training worlds and the held-out test worlds), daytime, without recovery bursts; camera and
# odometry are processed as GNM's process_bags.py does (4 Hz, trajectory folders of <i>.jpg + traj_data.pkl) and
# imported with the GNM importer (RGB only, cost unknown). Built on first use and cached by its settings under
# ${paths.cache_dir}/gnm-<hash>/ like the embedded robot data (mammoth.sim.gnm_export). The same loader settings
# as data=gnm (real imported GNM data: `experiment=nomad data=gnm` trains on those instead).
defaults:
  - gnm
  - _self_
datasets: []
prepare:
  _target_: mammoth.sim.gnm_export.ensure_gnm_standin
  _partial_: true
  cache_dir: ${paths.cache_dir}
  # Corpus size: as much driving as the embedded robot data by default (conf/sim/default.yaml `embedded`: 2 min
  # over 3 worlds); a scale that sets data.prepare.minutes / worlds for the robot data (cpu, demo) sizes this
  # corpus alike (its other robot-data settings, recovery, lidar_points, thermal_*, do not apply here). The
  # paper's GNM mixture is much larger than its robot data: raise these to give the pretraining more.
  minutes: 2.0
  worlds: 3
  depth: ${data.include_depth}   # FlowNav: also export the depth camera (depth/<i>.png), the GNM format has none

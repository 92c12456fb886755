# fix_node overrides for bags from `bathy_fix simulate` (bags/demo among them): the simulated
# sonar writes each beam's LaserScan intensity as its amplitude relative to a nominal beam
# (1 / its noise gain: the seed's beams above 35 are weaker), so each beam's sigma can follow
# its intensity. Layer it on config/fix_node.yaml:
#   bathy_fix replay bags/demo --out demo_out --params config/sim_sonar.yaml
#   bathy_fix replay BAG --out OUT --params config/closed_loop.yaml --params config/sim_sonar.yaml
#   fix_node --ros-args --params-file config/fix_node.yaml --params-file config/sim_sonar.yaml
# A recorded bag's intensities are the driver's (raw backscatter, device units): not these.
fix_node:
  ros__parameters:
    range_sigma_from_intensity: true

# fix_node overrides for a simulated sonar (sim_node, or any source publishing the
# simulator's LaserScans): each beam's intensity is its amplitude relative to a nominal beam
# (1 / its noise gain: the seed's beams above 35 are weaker), so each beam's sigma can follow
# it. Layer it on config/fix_node.yaml:
#   fix_node --ros-args --params-file config/fix_node.yaml --params-file config/sim_sonar.yaml
# `bathy_fix replay` needs no file for bags from `bathy_fix simulate`: their metadata declares
# the intensities, and scan_intensities 'auto' (the default) follows it.
# A recorded bag's intensities are the driver's (raw backscatter, device units): not these.
fix_node:
  ros__parameters:
    scan_intensities: relative_amplitude

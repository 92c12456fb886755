# marine_acoustic_msgs/PingInfo: settings of one sonar ping.
# centre frequency (Hz), 0 when unknown
float32 frequency
# sound speed (m/s) the sonar used for its ranges, 0 when unknown
float32 sound_speed
# -3 dB beam widths (rad), empty when not reported
float32[] tx_beamwidths
float32[] rx_beamwidths

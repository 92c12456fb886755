# marine_acoustic_msgs/SonarDetections: one multibeam ping's bottom detections.
# header.stamp is the transmit time of the ping.
std_msgs/Header header

PingInfo ping_info

# one flag per beam (0 = good), or empty
DetectionFlag[] flags

# two-way travel time of each beam (s)
float32[] two_way_travel_times

# transmit delay of each beam after header.stamp (s), or empty
float32[] tx_delays

# intensity of each detection (uncalibrated), or empty
float32[] intensities

# along-track steering angle of each beam (rad): + forward for a down-looking sonar
float32[] tx_angles

# across-track steering angle of each beam (rad): + starboard for a down-looking sonar
float32[] rx_angles

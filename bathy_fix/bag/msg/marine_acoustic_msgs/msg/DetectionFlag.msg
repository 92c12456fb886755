# marine_acoustic_msgs/DetectionFlag: the quality flag of one beam's detection.
# 0 = good; otherwise a bit mask of who flagged it bad.
uint8 DETECT_OK = 0
uint8 DETECT_BAD_SONAR = 1
uint8 DETECT_BAD_FILTER = 2
uint8 DETECT_BAD_USER = 4

uint8 flag

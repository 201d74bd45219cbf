# An AckermannDrive with a header (the field list of ros-drivers/ackermann_msgs).

std_msgs/Header header
AckermannDrive drive

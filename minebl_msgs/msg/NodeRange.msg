# Distance between an anchor and a target (target_id "camera" for the camera itself), Eq. 7.
string anchor_id
string target_id
float64 range       # (m)
float64 variance    # (m^2)

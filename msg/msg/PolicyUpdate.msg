# A trained novice policy for `bagger novice` (published latched by the arbiter).
std_msgs/Header header
uint64 model_version
# Encoding of `model`: "bagger-safetensors-v1" (a safetensors file, architecture in its metadata).
string format
uint8[] model

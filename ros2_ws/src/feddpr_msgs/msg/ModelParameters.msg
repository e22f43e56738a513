# Parameters of a federated model (policy + value network) as one flat float32 vector.
# Large models travel in chunks: data holds elements [chunk_offset, chunk_offset + len(data))
# of the flat vector; checksum covers the whole vector so the receiver checks it on arrival.

string[] tensor_names               # layout: tensor names in flat order (e.g. "policy.0.weight")
uint32[] tensor_ndims               # layout: rank of each tensor
uint32[] tensor_shapes              # layout: all tensors' dims, concatenated
uint64 num_parameters               # total elements of the flat vector
uint32 chunk_index                  # 0-based chunk carried by this message
uint32 num_chunks                   # chunks that make up the whole vector
uint64 chunk_offset                 # index of data[0] in the flat vector
float32[] data                      # dimensionless network weights, this chunk
string checksum                     # SHA-256 hex of the whole vector as little-endian float32

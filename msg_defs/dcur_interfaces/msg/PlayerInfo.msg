# A player's announcement (latched): the bag it plays, the curriculum that gates it,
# and how far it has got. A student checks it before asking for data.
uint64 total          # N: transitions in the bag
uint64 released       # transitions released so far (0 until a student asks)
string curriculum     # canonical curriculum spec, e.g. scale:c=1.1
uint64 start_step     # student clock at the first refresh step (update_after)
uint64 refresh_every  # the window is refreshed every this many student steps
uint32 observation_dim
uint32 action_dim
string env_id         # the bag's environment id
string bag            # the bag directory the player plays
string follows        # the teacher namespace a live player follows ("" for a finished bag)
string provenance     # the teacher data's provenance: its metadata.yaml custom_data as a JSON object

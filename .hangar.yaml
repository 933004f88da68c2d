# Marks this folder as a Hangar workspace: `hangar` run from any folder below finds it
# (as git finds `.git`). It may also configure a remote cache:
#   remote: { url: s3://bucket/prefix, mode: read }   # mode: read, write or off

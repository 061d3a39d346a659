# Test = the dataset's whole files; train / val = train/ and val/ parts of every other scene
# (no temporal cut: the files' own train/ · val/ parts are used as they are).
name: leave_one_out
use_extras: false   # add uni_examples and crowds_zara03 to training

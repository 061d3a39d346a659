# Test = the dataset's whole files; train / val = train/ and val/ parts of every other scene.
name: leave_one_out
cut: 0.7
val_share: 0.1
use_extras: false   # add uni_examples and crowds_zara03 to training

# PD for an arm whose dynamics are not the model: the gains the DHP profile uses (the article gives
# the three controllers one set of gains).  Every key not here is the shipped ../pd.yaml value.
gains:
  k_d: [1.0, 1.0, 1.0]       # see dhp.yaml beside this file

name: univ

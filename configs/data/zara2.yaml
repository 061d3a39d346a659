name: zara2

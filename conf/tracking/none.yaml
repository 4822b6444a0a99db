enabled: false
uri: null
experiment: wat

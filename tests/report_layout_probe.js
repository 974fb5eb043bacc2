// Test-only (tests/report/test_page.py): measures the laid-out QA report and writes what it found onto <body>.
// The report itself carries no such code; the test adds this script and its hash to a copy's CSP.
window.addEventListener("load",function(){
var out=[],d=document.documentElement,b=document.body;
if(d.scrollWidth>d.clientWidth+1){out.push("page scrolls sideways: "+d.scrollWidth+">"+d.clientWidth);}
var boxes=document.querySelectorAll(".table-box");
for(var i=0;i<boxes.length;i++){var t=boxes[i].firstElementChild;
 if(t.scrollWidth>boxes[i].clientWidth+1){out.push("cut table "+(t.id||i)+": "+t.scrollWidth+">"+boxes[i].clientWidth);}}
var secs=document.querySelectorAll("section");
for(var s=0;s<secs.length;s++){var r=secs[s].getBoundingClientRect(),kids=secs[s].children;
 for(var k=0;k<kids.length;k++){var c=kids[k].getBoundingClientRect();
  if(c.right>r.right+1||c.left<r.left-1){out.push("sticks out of "+secs[s].id+": "+kids[k].tagName);}
  if(k>0){var p=kids[k-1].getBoundingClientRect();if(c.height&&p.height&&c.top<p.bottom-1){out.push("overlap in "+secs[s].id+": "+kids[k-1].tagName+"/"+kids[k].tagName);}}}}
var tiles=document.querySelectorAll(".tile");
for(var a=0;a<tiles.length;a++){var ta=tiles[a].getBoundingClientRect();
 for(var z=a+1;z<tiles.length;z++){var tz=tiles[z].getBoundingClientRect();
  if(ta.left<tz.right-1&&tz.left<ta.right-1&&ta.top<tz.bottom-1&&tz.top<ta.bottom-1){out.push("tiles overlap "+a+"/"+z);}}
 var imgs=tiles[a].querySelectorAll("img");for(var m=0;m<imgs.length;m++){var ib=imgs[m].getBoundingClientRect();
  if(ib.right>ta.right+1){out.push("image outside tile "+a);}}}
var cells=document.querySelectorAll("td,th");
for(var q=0;q<cells.length;q++){if(cells[q].scrollWidth>cells[q].clientWidth+1){out.push("cell text cut: "+cells[q].textContent.slice(0,30));}}
b.setAttribute("data-layout-checked",String(boxes.length));
b.setAttribute("data-layout-problems",out.length?out.slice(0,20).join(" | "):"none");});
